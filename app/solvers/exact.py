"""qstore's exact composer: dynamic programming on the composed MDP over the stored graph.

With ``r_c = Σ w_i r_i`` on every stored edge, the best path of at most ``H`` steps from the
start to a goal is a finite-horizon control problem on a known deterministic graph, so it is
solved exactly, not bounded:

- on a DAG whose longest path from the start is at most ``H`` (the horizon cannot bind), one
  backward pass over the topological levels: ``V(s) = max_a r_c(s, a) + γ V(s')``, ``O(|E|)``;
- otherwise (cycles, or a binding horizon), backward induction on ``V_k``, the best return in
  at most ``k`` steps, ``O(H·|E|)``. It stops early only at a fixed point ``V_k = V_{k−1}``,
  after which every further ``V`` is the same, so stopping changes nothing.

Goals are absorbing (``V = 0``); a state from which no goal can be reached has ``V = −∞``.
Ties go to the lowest edge index (lowest action).
"""

from __future__ import annotations

import time

import numpy as np

from app.graph import FloatArray, Graph, IntArray
from app.solvers.common import NoPathError, Objective, Solution, SolverLimitError, score_path

MAX_VALUE_TABLE = 50_000_000
"""Backward induction keeps ``V_k`` for every k to walk the path forward: cap ``H × |S|``."""

GUARANTEE = (
    "optimal over the stored graph: no path of at most {h} steps from the start to a goal, "
    "over the edges every term recorded, has a higher composed return"
)


def _q_values(reward: FloatArray, gamma: float, v_dst: FloatArray) -> FloatArray:
    """``r + γ·V(s')``, ``−∞`` where ``V(s')`` is. Rewards are finite, so for γ > 0 IEEE
    arithmetic already gives ``−∞``; only γ = 0 would turn ``0·−∞`` into NaN."""
    if gamma > 0.0:
        return reward + gamma * v_dst
    return np.where(np.isfinite(v_dst), reward, -np.inf)


def _dag_values(graph: Graph, rc: FloatArray, goal: np.ndarray, gamma: float) -> FloatArray:
    """One backward pass over the levels; each level's edges are one contiguous slice."""
    assert graph.levels is not None
    v = np.where(goal, 0.0, -np.inf)
    dst = graph.dst
    goal_levels = set(np.searchsorted(graph.levels, np.flatnonzero(goal), "right").tolist())
    # searchsorted(levels, i, "right") is k + 1 for a state i of level k.
    for k, (s0, s1, e0, e1, offsets) in enumerate(graph.level_slices, start=2):
        best = np.maximum.reduceat(_q_values(rc[e0:e1], gamma, v[dst[e0:e1]]), offsets)
        if k in goal_levels:
            best[goal[s0:s1]] = 0.0
        v[s0:s1] = best
    return v


def _induction_values(
    graph: Graph, rc: FloatArray, goal: np.ndarray, gamma: float, horizon: int
) -> list[FloatArray]:
    """``[V_0, V_1, …, V_K]``, K ≤ horizon, stopping at a fixed point."""
    if (horizon + 1) * graph.n_states > MAX_VALUE_TABLE:
        raise SolverLimitError(
            f"horizon {horizon} × {graph.n_states} states exceeds the exact solver's value "
            f"table of {MAX_VALUE_TABLE} entries on a graph with cycles; lower the horizon",
            limit="horizon",
        )
    has_out = np.diff(graph.indptr) > 0
    starts = graph.indptr[:-1][has_out]
    values = [np.where(goal, 0.0, -np.inf)]
    for _ in range(horizon):
        prev = values[-1]
        v = np.full(graph.n_states, -np.inf)
        if len(starts):
            v[has_out] = np.maximum.reduceat(_q_values(rc, gamma, prev[graph.dst]), starts)
        v[goal] = 0.0
        if np.array_equal(v, prev):
            break
        values.append(v)
    return values


def _walk(
    graph: Graph, rc: FloatArray, goal: np.ndarray, gamma: float, budget: int,
    values: list[FloatArray],
) -> IntArray:
    """Follow the argmax forward with ``V_{b−1}``, the budget b dropping by one each step.

    ``V_k`` (best return in at most k steps) only grows with k, so starting from the least
    budget whose value is already the optimum gives a shortest optimal path: with γ = 1 and
    zero-reward cycles, a larger budget would let ties wander round a cycle.
    """
    path: list[int] = []
    s = graph.start
    indptr, dst = graph.indptr, graph.dst
    for t in range(budget):
        if goal[s]:
            break
        e0, e1 = int(indptr[s]), int(indptr[s + 1])
        v = values[min(budget - t - 1, len(values) - 1)]
        best = e0 + int(np.argmax(_q_values(rc[e0:e1], gamma, v[dst[e0:e1]])))
        path.append(best)
        s = int(dst[best])
    return np.asarray(path, dtype=np.int64)


def exact(graph: Graph, objective: Objective) -> Solution:
    """The optimal path over the stored graph; raises :class:`NoPathError` if there is none."""
    t0 = time.perf_counter()
    rc = graph.composed_reward(objective.weights)
    goal = objective.goal_mask(graph)
    h, gamma = objective.horizon, objective.gamma
    if graph.levels is not None and graph.max_depth is not None and graph.max_depth <= h:
        method = "dag"
        values = [_dag_values(graph, rc, goal, gamma)]
        iterations = len(graph.levels) - 2
    else:
        method = "backward-induction"
        values = _induction_values(graph, rc, goal, gamma, h)
        iterations = len(values) - 1
    top = values[min(h, len(values) - 1)]
    if not np.isfinite(top[graph.start]):
        raise NoPathError(
            f"no path of at most {h} steps from the start reaches a goal over the "
            f"{graph.n_edges} edges every term recorded"
        )
    optimum = top[graph.start]
    budget = next(
        (k for k, v in enumerate(values) if v[graph.start] == optimum), len(values) - 1
    )
    edges = _walk(graph, rc, goal, gamma, h if method == "dag" else budget, values)
    return score_path(
        graph,
        edges,
        objective,
        solver="exact",
        guarantee=GUARANTEE.format(h=h),
        stats={
            "method": method,
            "iterations": iterations,
            "solve_ms": (time.perf_counter() - t0) * 1000.0,
        },
    )
