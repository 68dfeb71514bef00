"""``qstore bench stochastic``: composing a stochastic model against a deterministic one on the
same states.

One random env of ``n`` states and 4 actions (cycles everywhere, a few goals), two terms. The
deterministic model records one successor per ``(s, a)``; the stochastic one, on the same
``(s, a)``, records ``b`` successors (the deterministic one and ``b − 1`` others) with their
counts. A compose's cost is what a request pays in-process once the terms' edges are loaded:
the graph build plus ``exact`` (for the stochastic one also its policy's evaluation, rows and
rollout), the least time of several runs taken in turn. The measure is the ratio of the two in
one run, against the target ``≤ b``. Each row also shows the deterministic graph's size and
both solvers' backward passes: the same horizon, run to its end by both (γ = 0.95 on cycles
reaches no fixed point), so the ratio compares equal passes over ``b``× the rows.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

import numpy as np

from app.core.graph import ModelEdges, TermMeta, build_graph
from app.core.graph_stochastic import build_stochastic_graph
from app.core.graph_stochastic import warm_up as warm_up_stochastic_graph
from app.solvers.common import Objective
from app.solvers.exact import exact, exact_stochastic
from app.solvers.exact import warm_up as warm_up_exact

N_ACTIONS = 4


def _terms(n: int, b: int, seed: int = 0) -> tuple[list[ModelEdges], list[ModelEdges],
                                                    np.ndarray]:
    """The deterministic and the stochastic model's terms (two each) on the same ``(s, a)``,
    and the goals. The deterministic model is the same for every ``b`` (drawn first, from
    ``seed``); the stochastic one adds ``b − 1`` successors to each ``(s, a)``, the recorded
    one keeping its reward."""
    rng = np.random.default_rng(seed)
    goals = np.sort(rng.choice(np.arange(1, n), size=max(1, n // 100), replace=False))
    is_goal = np.zeros(n, dtype=bool)
    is_goal[goals] = True
    src = np.repeat(np.flatnonzero(~is_goal), N_ACTIONS).astype(np.int64)
    action = np.tile(np.arange(N_ACTIONS, dtype=np.int64), len(src) // N_ACTIONS)
    first = rng.integers(0, n, size=len(src))
    det_reward = rng.uniform(-1.0, 1.0, size=(2, len(src)))
    extra = np.random.default_rng(seed + b)
    # b distinct successors per (s, a), the deterministic one first: offsets from it
    offsets = np.zeros((len(src), b), dtype=np.int64)
    offsets[:, 1:] = extra.integers(1, n, size=(len(src), b - 1))
    for _ in range(b):  # re-draw repeated offsets until each row's are distinct
        dup = (np.diff(np.sort(offsets, axis=1), axis=1) == 0).any(axis=1)
        if not dup.any():
            break
        offsets[dup, 1:] = extra.integers(1, n, size=(int(dup.sum()), b - 1))
    succ = (first[:, None] + offsets) % n
    order = np.argsort(succ, axis=1)
    succ = np.take_along_axis(succ, order, axis=1)
    counts = extra.integers(1, 50, size=succ.shape)
    det, sto = [], []
    for i in range(2):
        reward = extra.uniform(-1.0, 1.0, size=succ.shape)
        reward[order == 0] = det_reward[i]  # the recorded successor keeps its reward
        meta = TermMeta(model_id=i + 1)
        det.append(ModelEdges(src, action, first.astype(np.int64), np.full(len(src), np.nan),
                              det_reward[i], np.ones(len(src), dtype=np.int64), 0.95, meta))
        sto.append(ModelEdges(np.repeat(src, b), np.repeat(action, b),
                              succ.reshape(-1).astype(np.int64), np.full(succ.size, np.nan),
                              reward.reshape(-1), counts.reshape(-1).astype(np.int64), 0.95,
                              meta, stochastic=True))
    return det, sto, goals.astype(np.int64)


def _deterministic(terms: list[ModelEdges], goals: np.ndarray, objective: Objective) -> None:
    exact(build_graph(terms, N_ACTIONS, 0, goals), objective)


def _stochastic(terms: list[ModelEdges], objective: Objective) -> None:
    exact_stochastic(build_stochastic_graph(terms, N_ACTIONS, 0), objective)


def _interleaved_ms(first: Any, second: Any, repeats: int) -> tuple[float, float]:
    """Each function's least time of ``repeats`` runs, the two taken in turn, so that load
    from anything else beside the benchmark weighs on both alike."""
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for fn, out in ((first, times[0]), (second, times[1])):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return min(times[0]) * 1000.0, min(times[1]) * 1000.0


def bench_stochastic(n: int = 20_000, successors: tuple[int, ...] = (1, 2, 4, 8),
                     horizon: int = 100, repeats: int = 5) -> list[dict[str, Any]]:
    """One row per ``b``: the deterministic and stochastic compose times and their ratio."""
    warm_up_exact()  # both dynamics
    warm_up_stochastic_graph()
    rows = []
    for b in successors:
        det, sto, goals = _terms(n, b)
        objective = Objective((1.0, 0.5), goals, horizon, 0.95)

        det_ms, sto_ms = _interleaved_ms(partial(_deterministic, det, goals, objective),
                                         partial(_stochastic, sto, objective), repeats)
        graph = build_stochastic_graph(sto, N_ACTIONS, 0)
        det_graph = build_graph(det, N_ACTIONS, 0, goals)
        # the two do the same passes: shown, so the ratio is read as one of equal work
        passes = (exact(det_graph, objective).stats["iterations"],
                  exact_stochastic(graph, objective).stats["iterations"])
        rows.append({"states": graph.n_states, "state_actions": graph.n_choices,
                     "successors": b, "outcomes": graph.n_edges, "horizon": horizon,
                     "deterministic_states": det_graph.n_states,
                     "deterministic_edges": det_graph.n_edges,
                     "deterministic_passes": passes[0], "stochastic_passes": passes[1],
                     "deterministic_ms": det_ms, "stochastic_ms": sto_ms,
                     "ratio": sto_ms / det_ms, "target": float(b),
                     "within_target": sto_ms / det_ms <= b})
    return rows
