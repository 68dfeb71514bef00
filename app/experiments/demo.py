"""``qstore demo``: the whole loop on a fresh SQLite store.

Start the service, run two workers (``path``, ``gold``) that stream their edges while they
train, compose ``path + gold`` with ``exact`` over HTTP, and set it beside the env's true
optimum and training from scratch on the sum.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from app.client import Client
from app.experiments.render import grid_png, grid_text
from app.rl.agents import TabularConfig
from app.rl.evaluate import train_from_scratch, true_optimum
from app.rl.grid import make_grid
from app.server_process import running_server
from app.worker import train_and_stream

TASKS = ("path", "gold")


def _fresh_sqlite(path: Path) -> str:
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)
    return f"sqlite:///{path}"


def time_compose(
    client: Client, body: dict[str, Any], repeats: int
) -> tuple[dict[str, Any], float]:
    """The response and the median wall time of ``repeats`` warm calls, in seconds."""
    result = client.compose(body)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        client.compose(body)
        times.append(time.perf_counter() - t0)
    return result, statistics.median(times)


def run_demo(size: int = 8, out_dir: str = "demo-out", episodes: int = 1000, seed: int = 0) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    url = _fresh_sqlite(out.resolve() / "qstore-demo.db")
    mdp = make_grid(size)
    weights = dict.fromkeys(TASKS, 1.0)
    print(f"qstore demo: {size}×{size} Grid World, store {url}")
    with running_server(url) as base, Client(base) as client:
        print(f"service up at {base}; training {', '.join(TASKS)} with two workers ...")
        configs = [TabularConfig(episodes=episodes, seed=seed + i) for i in range(len(TASKS))]
        with ThreadPoolExecutor(len(TASKS)) as pool:
            models = list(pool.map(
                lambda i: train_and_stream(Client(base), mdp, TASKS[i], configs[i], position=i),
                range(len(TASKS)),
            ))
        for m in models:
            print(f"  model {m['id']}: {m['task']} v{m['version']}, {m['n_edges']} edges, "
                  f"{m['status']}")
        body = {"env": mdp.name, "terms": [{"model": m["id"], "weight": 1.0} for m in models]}
        t0 = time.perf_counter()
        client.compose(body)
        cold = time.perf_counter() - t0
        result, warm = time_compose(client, body, repeats=50)

    states = [result["path"][0]["state"]] + [s["next_state"] for s in result["path"]]
    optimum = true_optimum(mdp, weights)
    scratch = train_from_scratch(mdp, weights, TabularConfig(episodes=episodes, seed=seed))
    scratch_s = scratch.train_seconds + scratch.inference_seconds

    print()
    print(grid_text(size, states))
    print()
    print(f"composed return (exact, path + gold): {result['return']:.1f}   "
          f"reached goal: {result['reached_goal']}")
    print("  per term: " + ", ".join(f"{t['task']} {t['return']:.1f}"
                                      for t in result["term_returns"]))
    print(f"true optimum of the env:              {optimum.ret:.1f}   (3W+195 = {3 * size + 195})")
    print(f"training from scratch on the sum:     {scratch.ret:.1f}   in {scratch_s * 1000:.1f} ms "
          f"({episodes} episodes, reached goal: {scratch.rollout.reached_goal})")
    print(f"compose over HTTP:                    {warm * 1000:.2f} ms warm (median of 50), "
          f"{cold * 1000:.2f} ms cold (loads the graph)")
    print(f"speed-up (training + inference) / compose: {scratch_s / warm:.0f}× warm, "
          f"{scratch_s / cold:.0f}× cold")
    stats = result["stats"]
    print(f"graph: {stats['states']} states, {stats['edges']} edges every term recorded, "
          f"{stats['left_out']} left out (recorded by one term only)")
    png = grid_png(
        size, states, out / "demo-grid.png",
        f"path + gold on {size}×{size}: composed {result['return']:.0f}, "
        f"optimum {optimum.ret:.0f}, scratch {scratch.ret:.0f}",
    )
    print(f"picture: {png}")
