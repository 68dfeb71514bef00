"""``qstore bench front``: fronts in-process, and a batch compose against single composes.

- The Pareto front and the CCS of MO-Gymnasium's Deep Sea Treasure (concave) and of fruit
  tree at depths 5, 6 and 7 (6 objectives), on their full models, in-process (the extra
  ``gym``); the CCS's oracle calls against its size.
- 1 000 weight vectors in one ``POST /compose`` (``weights``) against 1 000 single composes
  of the same vectors over HTTP, on one warm connection, in one run.
"""

from __future__ import annotations

import tempfile
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from app.core.mdp import TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import full_graph
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.solvers import Objective
from app.solvers.fronts.convex import convex_front
from app.solvers.fronts.pareto import pareto_front
from app.solvers.registry import warm_up
from qstore_lab.bench import median_time

BATCH_TASKS = ("path", "gold", "hazard", "step-cost")


def _post_full_model(client: Client, mdp: TabularMDP, task: str) -> int:
    """``task``'s every available edge with its reward, as an external model, sealed."""
    model = client.request("POST", f"/envs/{mdp.name}/models",
                           json={"task": task, "algorithm": "external", "gamma": 1.0})["id"]
    src, action = np.nonzero(mdp.next_state >= 0)
    lines = [
        f'{{"src": {s}, "action": {a}, "dst": {d}, "q": 0.0, "reward": {r!r}, "visits": 1}}'
        for s, a, d, r in zip(src.tolist(), action.tolist(),
                              mdp.next_state[src, action].tolist(),
                              mdp.rewards[task][src, action].tolist(), strict=True)
    ]
    client.post_edges(model, ("\n".join(lines) + "\n").encode())
    client.seal(model)
    return int(model)


def bench_batch(size: int = 8, vectors: int = 1000, repeats: int = 3) -> dict[str, Any]:
    """One batch of ``vectors`` weight vectors against as many single composes."""
    mdp = make_grid(size)
    rng = np.random.default_rng(0)
    weights = np.round(rng.uniform(-1.0, 3.0, size=(vectors, len(BATCH_TASKS))), 4).tolist()
    with tempfile.TemporaryDirectory() as tmp, \
            running_server(f"sqlite:///{Path(tmp) / 'front.db'}") as base, Client(base) as client:
        client.request("POST", "/envs", json={
            "name": mdp.name, "n_states": mdp.n_states, "n_actions": mdp.n_actions,
            "start": int(mdp.start), "goals": mdp.goals.tolist(), "horizon": mdp.horizon})
        ids = [_post_full_model(client, mdp, task) for task in BATCH_TASKS]
        batch_body = {"env": mdp.name, "terms": [{"model": i} for i in ids], "weights": weights}

        def singles() -> list[dict[str, Any]]:
            return [client.compose({"env": mdp.name, "terms": [
                {"model": i, "weight": w} for i, w in zip(ids, row, strict=True)]})
                for row in weights]

        batch = client.compose(batch_body)  # warm: the graph is cached from here on
        batch_s = median_time(lambda: client.compose(batch_body), repeats)
        one_by_one = singles()
        singles_s = median_time(singles, repeats)
    same = all(r["return"] == s["return"] and r["path"] == s["path"]
               for r, s in zip(batch["results"], one_by_one, strict=True))
    return {
        "env": mdp.name, "terms": len(BATCH_TASKS), "edges": batch["stats"]["edges"],
        "vectors": vectors, "batch_ms": batch_s * 1000,
        "batch_solve_ms": batch["stats"]["solve_ms"], "singles_ms": singles_s * 1000,
        "single_ms": singles_s * 1000 / vectors, "speedup": singles_s / batch_s,
        "answers_equal": same,
    }


def missing_extra() -> str | None:
    """Why the MO-Gymnasium part cannot run here, ``None`` if it can."""
    try:
        import mo_gymnasium  # noqa: F401

        from app.envs.kinds.farama.importer import import_env  # noqa: F401
    except ImportError as exc:
        return f"MO-Gymnasium envs cannot be imported ({exc}; the extra 'gym')"
    return None


def _mo_env(env_id: str, **kwargs: Any) -> TabularMDP:
    from app.envs.kinds.farama.importer import import_env  # the extra 'gym'

    built, _ = import_env(env_id, kwargs, mo=True)
    mdp: TabularMDP = built.mdp
    return mdp


def bench_fronts(repeats: int = 5) -> list[dict[str, Any]]:
    """The Pareto front and the CCS of DST (concave) and fruit trees 5–7, in-process."""
    warm_up()
    rows = []
    for name, env_id, kwargs, gammas in (
        ("dst-concave", "deep-sea-treasure-concave-v0", {}, (1.0, 0.99)),
        *((f"fruit-tree-{d}", "fruit-tree-v0", {"depth": d}, (1.0,)) for d in (5, 6, 7)),
    ):
        mdp = _mo_env(env_id, **kwargs)
        tasks = list(mdp.tasks)
        graph = full_graph(mdp, tasks)
        for gamma in gammas:
            objective = Objective((1.0,) * len(tasks), mdp.goals, mdp.horizon, gamma)
            pareto = pareto_front(graph, objective, max_points=10**6, max_work=10**12)
            convex = convex_front(graph, objective, None, max_points=10**6, max_calls=10**7)
            pareto_s = median_time(partial(pareto_front, graph, objective, max_points=10**6,
                                           max_work=10**12), repeats)
            convex_s = median_time(partial(convex_front, graph, objective, None,
                                           max_points=10**6, max_calls=10**7), repeats)
            rows.append({
                "env": name, "objectives": len(tasks), "gamma": gamma,
                "states": graph.n_states, "edges": graph.n_edges,
                "pareto_points": len(pareto.points), "pareto_ms": pareto_s * 1000,
                "ccs_points": len(convex.points), "ccs_ms": convex_s * 1000,
                "oracle_calls": convex.stats["oracle_calls"],
                "calls_per_point": int(convex.stats["oracle_calls"] or 0) / len(convex.points),
            })
    return rows
