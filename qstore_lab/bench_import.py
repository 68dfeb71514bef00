"""``qstore bench import``: how fast the importer reads a Gymnasium env's dynamics.

States enumerated per second on each env (a median of repeats for the small ones, one run
for the largest, four-room's ≈ 10^5 states), with the env steps it took: ``P``-table envs
are read, not stepped; the others are stepped ``1 + RESTEPS`` times per transition (the
determinism check).
"""

from __future__ import annotations

import statistics
import time
import warnings
from typing import Any

from app.envs.kinds.farama.importer import RESTEPS, import_env

ENVS: tuple[tuple[str, dict[str, Any], bool], ...] = (
    ("Taxi-v4", {}, False),
    ("deep-sea-treasure-v0", {}, True),
    ("deep-sea-treasure-mirrored-v0", {}, True),
    ("fruit-tree-v0", {"depth": 7}, True),
    ("four-room-v0", {}, True),
)
"""The envs measured, the largest last."""


def missing_extra() -> str | None:
    """Why the benchmark cannot run here (the extra ``gym`` is not installed), or ``None``."""
    try:
        import gymnasium  # noqa: F401
        import mo_gymnasium  # noqa: F401
    except ImportError:
        return "the extra 'gym' (gymnasium, mo-gymnasium) is not installed"
    return None


def bench_import(quick: bool = False, max_states: int = 1_000_000) -> list[dict[str, Any]]:
    rows = []
    envs = ENVS[:-1] if quick else ENVS
    for env_id, kwargs, mo in envs:
        repeats = 1 if env_id == "four-room-v0" else (3 if quick else 5)
        times = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium's notes on float32 reward bounds
            for _ in range(repeats):
                t0 = time.perf_counter()
                built, stats = import_env(env_id, kwargs, mo=mo, max_states=max_states)
                times.append(time.perf_counter() - t0)
        seconds = statistics.median(times)
        rows.append({
            "env": env_id + ("" if not kwargs else f" {kwargs}"),
            "method": stats.method,
            "states": stats.states,
            "ids": built.mdp.n_states,
            "env_steps": stats.steps,
            "seconds": round(seconds, 4),
            "states_per_s": round(stats.states / seconds),
            "steps_per_state": round(stats.steps / stats.states, 2) if stats.steps else 0,
            "resteps": RESTEPS if stats.method == "step" else 0,
        })
        print(f"  {rows[-1]['env']}: {stats.states} states in {seconds:.3f} s", flush=True)
    return rows
