"""``qstore demo``: the whole loop on a fresh SQLite store.

Start the service, run one worker per task that streams its edges while it trains, compose the
sum of the tasks with ``exact`` over HTTP, and set it beside the env's true optimum and
training from scratch on the sum. Two envs:

- ``grid`` (default): ``path + gold`` on Grid World, drawn as text and as a PNG;
- ``query``: ``closeness + coverage`` on Query Refinement, printed as the sequence of queries
  and the reviews they return.
"""

from __future__ import annotations

import statistics
import textwrap
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.core.mdp import TabularMDP
from app.envs.kinds.grid.picture import grid_text
from app.envs.kinds.query.corpus import Review
from app.envs.kinds.query.model import GOAL_BONUS, QueryEnv, build_query
from app.envs.registry import build
from app.plots.render import grid_png
from app.rl.agents import TabularConfig
from app.rl.evaluate import ScratchResult, train_from_scratch, true_optimum
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.sdk.worker import train_and_stream
from app.solvers.common import Solution

GRID_TASKS = ("path", "gold")
QUERY_TASKS = ("closeness", "coverage")
GRID_EPSILON_DECAY = 0.99
"""The paper's code's."""
QUERY_EPSILON_DECAY = 0.998
"""Slower than the paper's 0.99: with 0.99 each query source explores ~75% of the edges in
reach and the two share only ~60%, and a composition can only use edges both recorded."""
COMPOSE_REPEATS = 50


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


@dataclass(frozen=True)
class LoopResult:
    """What one run of the loop measured."""

    models: list[dict[str, Any]]
    result: dict[str, Any]
    """The compose response."""
    states: list[int]
    """The composed path's states, start first."""
    cold: float
    """Seconds of the first compose (it loads the graph)."""
    warm: float
    """Median seconds of the next ones."""
    optimum: Solution
    scratch: ScratchResult
    episodes: int

    @property
    def scratch_seconds(self) -> float:
        return self.scratch.train_seconds + self.scratch.inference_seconds


def run_loop(
    mdp: TabularMDP,
    tasks: Sequence[str],
    out: Path,
    episodes: int,
    seed: int,
    epsilon_decay: float,
) -> LoopResult:
    """Serve a fresh store, train and stream each task in its own worker, compose their sum
    with ``exact`` over HTTP (timed), then the env's optimum and training from scratch."""
    out.mkdir(parents=True, exist_ok=True)
    url = _fresh_sqlite(out.resolve() / "qstore-demo.db")
    weights = dict.fromkeys(tasks, 1.0)
    with running_server(url) as base, Client(base) as client:
        print(f"service up at {base} (store {url}); training {', '.join(tasks)} with "
              f"{len(tasks)} workers ...")
        configs = [TabularConfig(episodes=episodes, seed=seed + i, epsilon_decay=epsilon_decay)
                   for i in range(len(tasks))]
        with ThreadPoolExecutor(len(tasks)) as pool:
            models = list(pool.map(
                lambda i: train_and_stream(Client(base), mdp, tasks[i], configs[i], position=i),
                range(len(tasks)),
            ))
        for m in models:
            print(f"  model {m['id']}: {m['task']} v{m['version']}, {m['n_edges']} edges, "
                  f"{m['status']}")
        body = {"env": mdp.name, "terms": [{"model": m["id"], "weight": 1.0} for m in models]}
        t0 = time.perf_counter()
        client.compose(body)
        cold = time.perf_counter() - t0
        result, warm = time_compose(client, body, repeats=COMPOSE_REPEATS)
    states = [result["path"][0]["state"]] + [s["next_state"] for s in result["path"]]
    optimum = true_optimum(mdp, weights)
    scratch = train_from_scratch(
        mdp, weights, TabularConfig(episodes=episodes, seed=seed, epsilon_decay=epsilon_decay)
    )
    return LoopResult(models, result, states, cold, warm, optimum, scratch, episodes)


def print_summary(
    loop: LoopResult, tasks: Sequence[str], optimum_note: str = "", digits: int = 1
) -> None:
    """The numbers every demo reports: composed, optimum, scratch, speed-up, graph."""
    result, scratch = loop.result, loop.scratch
    label = " + ".join(tasks)
    print(f"composed return (exact, {label}): {result['return']:.{digits}f}   "
          f"reached goal: {result['reached_goal']}")
    print("  per term: " + ", ".join(f"{t['task']} {t['return']:.{digits}f}"
                                      for t in result["term_returns"]))
    print(f"true optimum of the env: {loop.optimum.ret:.{digits}f}{optimum_note}")
    print(f"training from scratch on the sum: {scratch.ret:.{digits}f}   in "
          f"{loop.scratch_seconds * 1000:.1f} ms ({loop.episodes} episodes, reached goal: "
          f"{scratch.rollout.reached_goal})")
    print(f"compose over HTTP: {loop.warm * 1000:.2f} ms warm (median of {COMPOSE_REPEATS}), "
          f"{loop.cold * 1000:.2f} ms cold (loads the graph)")
    print(f"speed-up (training + inference) / compose: {loop.scratch_seconds / loop.warm:.0f}× "
          f"warm, {loop.scratch_seconds / loop.cold:.0f}× cold")
    stats = result["stats"]
    print(f"graph: {stats['states']} states, {stats['edges']} edges every term recorded, "
          f"{stats['left_out']} left out (recorded by one term only)")


def run_demo(
    size: int = 8,
    out_dir: str = "demo-out",
    episodes: int = 1000,
    seed: int = 0,
    epsilon_decay: float | None = None,
) -> None:
    """``path + gold`` on a ``size``×``size`` Grid World."""
    out = Path(out_dir)
    mdp = build("grid", {"size": size}).mdp
    print(f"qstore demo: {size}×{size} Grid World")
    decay = GRID_EPSILON_DECAY if epsilon_decay is None else epsilon_decay
    loop = run_loop(mdp, GRID_TASKS, out, episodes, seed, decay)
    print()
    print(grid_text(size, loop.states))
    print()
    print_summary(loop, GRID_TASKS, f"   (3W+195 = {3 * size + 195})")
    png = grid_png(
        size, loop.states, out / "demo-grid.png",
        f"path + gold on {size}×{size}: composed {loop.result['return']:.0f}, "
        f"optimum {loop.optimum.ret:.0f}, scratch {loop.scratch.ret:.0f}",
    )
    print(f"picture: {png}")


# --- Query Refinement ------------------------------------------------------------------------


def _snippet(review: Review | None, width: int = 90) -> str:
    if review is None:
        return "(no review)"
    text = textwrap.shorten(review.text, width=width, placeholder=" …")
    return f'[{review.asin}] ★{review.overall:.0f} "{review.summary}" — {text}'


def query_transcript(env: QueryEnv, path: Sequence[dict[str, Any]]) -> list[str]:
    """The composed path as a person reads it: each query, the review it returns, its
    similarity to the target and the features it covers, and the step's reward."""
    lines = []

    def describe(step: int, state: int, head: str) -> None:
        covered = ", ".join(env.covered_features(state)) or "none"
        goal = "   ← goal" if env.mdp.is_goal(state) else ""
        lines.append(f"{step:>3}. {head}query “{env.query(state)}”{goal}")
        lines.append(f"       {_snippet(env.review(state))}")
        lines.append(f"       similarity to target {env.similarity[state]:.3f}; covers "
                     f"{env.coverage(state)}: {covered}")

    if not path:
        return lines
    describe(0, int(path[0]["state"]), "")
    for i, p in enumerate(path, start=1):
        head = f"{env.mdp.action_names[int(p['action'])]} (reward {p['reward']:+.3f}) → "
        describe(i, int(p["next_state"]), head)
    return lines


def run_query_demo(
    out_dir: str = "demo-out",
    episodes: int = 1000,
    seed: int = 0,
    epsilon_decay: float | None = None,
    **query: Any,
) -> None:
    """``closeness + coverage`` on Query Refinement (the paper's Example 1), on the env that
    :func:`~app.envs.kinds.query.model.build_query` builds of ``query``."""
    t0 = time.perf_counter()
    env = build_query(**query)
    built = time.perf_counter() - t0
    mdp, params = env.mdp, env.mdp.params
    decay = QUERY_EPSILON_DECAY if epsilon_decay is None else epsilon_decay
    print(f"qstore demo: Query Refinement {mdp.name}: {mdp.n_states} states, actions "
          f"{', '.join(mdp.action_names)}; {'a DAG' if params['is_dag'] else 'has cycles'}")
    print(f"  corpus {env.corpus.source} ({len(env.corpus)} reviews), {params['embeddings']} "
          f"embeddings, built in {built * 1000:.0f} ms")
    print(f"  target review #{env.target}: {_snippet(env.target_review)}")
    print(f"  {len(mdp.goals)} goal queries (chosen review's similarity to the target ≥ "
          f"{params['goal_threshold']}), +{GOAL_BONUS:g} closeness on entering one; a feature "
          f"counts as covered at similarity ≥ {params['coverage_threshold']}; horizon "
          f"{mdp.horizon}")
    print(f"  ε decays by {decay} an episode" + (
        " (the paper's 0.99 leaves the two sources sharing too few edges here)"
        if epsilon_decay is None else ""))
    loop = run_loop(mdp, QUERY_TASKS, Path(out_dir), episodes, seed, decay)
    lines = query_transcript(env, loop.result["path"])
    print()
    print("the composed refinement, query by query:")
    print("\n".join(lines))
    print()
    print_summary(loop, QUERY_TASKS, digits=3)
    transcript = Path(out_dir) / "demo-query.txt"
    transcript.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"transcript: {transcript}")


def run_named(env: str, *, size: int, query: dict[str, Any], out_dir: str, episodes: int,
              seed: int, epsilon_decay: float | None) -> None:
    """``qstore demo --env grid | query``: :func:`run_demo` on a ``size`` grid, or
    :func:`run_query_demo` on the env ``query`` sets (the query kind's options)."""
    if env == "query":
        run_query_demo(out_dir=out_dir, episodes=episodes, seed=seed,
                       epsilon_decay=epsilon_decay, **query)
    else:
        run_demo(size=size, out_dir=out_dir, episodes=episodes, seed=seed,
                 epsilon_decay=epsilon_decay)
