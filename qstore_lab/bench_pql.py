"""``qstore bench front --pql``: qstore's exact fronts against morl-baselines' Pareto Q-Learning,
on Deep Sea Treasure (concave) and fruit tree at depth 7.

PQL (Van Moffaert & Nowé 2014, morl-baselines' tabular implementation, the benchmark anchor of
issue 9) trains in the env inside qstore's recording wrapper
(:class:`app.sdk.recording.RecordEdges`),
so every transition it takes becomes an edge of one vector-reward model on a live server. It
trains chunk by chunk until the hypervolume of the policies it tracks (its own
``track_policy``, each vector of its front followed in a fresh env) reaches that of the env's
published ``pareto_front(γ)``, or its budget ends. Then ``POST /front`` computes the exact Pareto
front and CCS over the edges that training recorded. Both hypervolumes are pymoo's, from one
reference point; times are wall clock: PQL's training (recording included), qstore's request
(the first, which loads the graph and computes, and the median of 3 more; a warm ``convex``
answers from the cached CCS).

Needs the extra ``pql`` and ``pip install --no-deps morl-baselines`` (see pyproject.toml).
"""

from __future__ import annotations

import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from app.core.graph import FloatArray
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.solvers.fronts.metrics import hypervolume
from qstore_lab.bench import median_time

INSTALL = "pip install -e '.[pql]' && pip install --no-deps 'morl-baselines==1.3.0'"


def missing_pql() -> str | None:
    """Why PQL cannot run here, ``None`` if it can."""
    try:
        import mo_gymnasium  # noqa: F401
        from morl_baselines.multi_policy.pareto_q_learning.pql import PQL  # noqa: F401
        from pymoo.indicators.hv import HV  # noqa: F401
    except ImportError as exc:
        return f"morl-baselines' Pareto Q-Learning cannot be imported ({exc}; {INSTALL})"
    return None


def _hv(points: Any, ref: FloatArray) -> float:
    pts = np.asarray(list(points), dtype=np.float64).reshape(-1, len(ref))
    value = hypervolume(pts, ref) if len(pts) else 0.0
    return 0.0 if value is None else value


REACHED = 1e-6
"""PQL's hypervolume is the published front's within this (relative): fruit tree pays float32
rewards, so the returns it tracks differ from the published ones in the 8th digit."""

ENVS: tuple[tuple[str, dict[str, Any], tuple[float, ...]], ...] = (
    ("deep-sea-treasure-concave-v0", {}, (0.0, -25.0)),
    ("fruit-tree-v0", {"depth": 7}, (0.0,) * 6),
)
"""What ``--pql`` runs: env id, kwargs, hypervolume reference point (morl-baselines' own)."""


def bench_pql(env_id: str = "deep-sea-treasure-concave-v0", kwargs: dict[str, Any] | None = None,
              ref_point: tuple[float, ...] = (0.0, -25.0), gamma: float = 1.0,
              chunk: int = 5_000, budget: int = 200_000, seed: int = 1) -> dict[str, Any]:
    """One PQL run against qstore's fronts over the edges it recorded (PQL's own DST
    settings: ε from 1 to 0.2 over 50 000 steps, the hypervolume action score)."""
    kwargs = dict(kwargs or {})
    from morl_baselines.multi_policy.pareto_q_learning.pql import PQL

    from app.contract.models import ModelCreate
    from app.envs.kinds.farama.importer import make_env
    from app.sdk.recording import RecordEdges, gym_env_of

    ref = np.asarray(ref_point, dtype=np.float64)
    published = np.asarray(
        make_env(env_id, kwargs, mo=True).unwrapped.pareto_front(gamma=gamma), dtype=np.float64)
    true_hv = _hv(published, ref)
    with tempfile.TemporaryDirectory() as tmp, \
            running_server(f"sqlite:///{Path(tmp) / 'pql.db'}") as base, Client(base) as client:
        env = client.request("POST", "/envs", json={
            "name": "pql", "kind": "mo-gymnasium", "params": {"id": env_id, "kwargs": kwargs}})
        model = client.create_model("pql", ModelCreate(
            task="pql", algorithm="external", gamma=gamma, seed=seed,
            components=env["reward_names"]))
        recorder = RecordEdges(gym_env_of(env), client, int(model["id"]))
        eval_env = make_env(env_id, kwargs, mo=True)
        agent = PQL(recorder, ref, gamma=gamma, initial_epsilon=1.0,
                    epsilon_decay_steps=50_000, final_epsilon=0.2, seed=seed, log=False)
        train_s, steps, pql_hv = 0.0, 0, 0.0
        tracked: list[FloatArray] = []
        while steps < budget and pql_hv < true_hv * (1 - REACHED):
            steps = min(steps + chunk, budget)
            t0 = time.perf_counter()
            agent.train(total_timesteps=steps, eval_env=eval_env, ref_point=ref,
                        log_every=budget + 1)
            train_s += time.perf_counter() - t0
            tracked = [agent.track_policy(v, eval_env) for v in agent.get_local_pcs(state=0)]
            pql_hv = _hv(tracked, ref)
        recorder.close()  # the last edges sent, the model sealed
        fronts: dict[str, dict[str, Any]] = {}
        for kind in ("pareto", "convex"):
            body = {"env": "pql", "kind": kind, "gamma": gamma, "ref_point": list(ref_point),
                    "terms": [{"model": model["id"], "component": c}
                              for c in env["reward_names"]]}
            t0 = time.perf_counter()
            answer = client.front(body)  # the first: the graph loaded, the CCS computed
            cold_ms = (time.perf_counter() - t0) * 1000.0
            fronts[kind] = {**answer, "cold_ms": cold_ms,
                            "warm_ms": median_time(partial(client.front, body), 3) * 1000.0}
    pareto, convex = fronts["pareto"], fronts["convex"]
    found = np.asarray([p["returns"] for p in pareto["points"]], dtype=np.float64)
    return {
        "env": env_id + "".join(f" {k}={v}" for k, v in kwargs.items()), "gamma": gamma,
        "ref_point": list(ref_point),
        "published_points": len(published), "published_hv": true_hv,
        "pql_steps": steps, "pql_train_s": train_s, "pql_points": len(tracked),
        "pql_hv": pql_hv, "pql_reached": pql_hv >= true_hv * (1 - REACHED),
        "recorded_edges": pareto["stats"]["edges"],
        "qstore_pareto_points": len(found), "qstore_pareto_hv": pareto["metrics"]["hypervolume"],
        "qstore_pareto_cold_ms": pareto["cold_ms"], "qstore_pareto_ms": pareto["warm_ms"],
        "qstore_ccs_points": len(convex["points"]), "qstore_ccs_cold_ms": convex["cold_ms"],
        "qstore_ccs_ms": convex["warm_ms"],
        "qstore_equals_published": _same(found, published),
    }


def _same(a: FloatArray, b: FloatArray, tol: float = 1e-6) -> bool:
    """The same set of vectors, within ``tol`` (the env pays float32 rewards)."""
    def covered(x: FloatArray, y: FloatArray) -> bool:
        return all(bool(np.any(np.all(np.abs(y - v) <= tol * np.maximum(1.0, np.abs(v)),
                                      axis=1))) for v in x)
    return len(a) == len(b) and covered(a, b) and covered(b, a)
