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
Ties go to the lowest edge index (lowest action). The loops are compiled with numba: the
same code in numpy pays a fixed cost per level or per step that dominates small graphs.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.graph import FloatArray, Graph, IntArray
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    composed_rewards,
    score_path,
)

BoolArray = NDArray[np.bool_]

MAX_VALUE_TABLE = 50_000_000
"""Backward induction keeps ``V_k`` for every k to walk the path forward: cap ``H × |S|``."""

GUARANTEE = (
    "optimal over the stored graph: no path of at most {h} steps from the start to a goal, "
    "over the edges every term recorded, has a higher composed return"
)


@njit(cache=True)
def _best_edge(
    s: int, indptr: IntArray, dst: IntArray, rc: FloatArray, gamma: float, v: FloatArray
) -> tuple[int, float]:
    """The edge out of ``s`` maximising ``r_c + γ·V(s')`` and that value; ``(−1, −∞)`` if no
    successor reaches a goal. Ties go to the first edge (the lowest action)."""
    best_e, best_q = -1, -np.inf
    for e in range(indptr[s], indptr[s + 1]):
        vd = v[dst[e]]
        if vd == -np.inf:  # skipped, not added: with γ = 0, 0·−∞ would be NaN
            continue
        q = rc[e] + gamma * vd
        if q > best_q:
            best_e, best_q = e, q
    return best_e, best_q


@njit(cache=True)
def _dag_values(
    indptr: IntArray, dst: IntArray, rc: FloatArray, goal: BoolArray, gamma: float
) -> FloatArray:
    """One backward pass: on a DAG, :func:`app.graph.build_graph` numbers states so that every
    edge goes to a lower id, so ascending ids is a reverse topological order."""
    n = len(indptr) - 1
    v = np.full(n, -np.inf)
    for s in range(n):
        v[s] = 0.0 if goal[s] else _best_edge(s, indptr, dst, rc, gamma, v)[1]
    return v


@njit(cache=True)
def _induction_values(
    indptr: IntArray, dst: IntArray, rc: FloatArray, goal: BoolArray, gamma: float,
    horizon: int,
) -> FloatArray:
    """Rows ``V_0, V_1, …, V_K`` (K ≤ horizon) of the best return in at most k steps,
    stopping at the first fixed point ``V_K = V_{K−1}``."""
    n = len(indptr) - 1
    values = np.empty((horizon + 1, n))
    for s in range(n):
        values[0, s] = 0.0 if goal[s] else -np.inf
    for k in range(1, horizon + 1):
        changed = False
        for s in range(n):
            v = 0.0 if goal[s] else _best_edge(s, indptr, dst, rc, gamma, values[k - 1])[1]
            values[k, s] = v
            changed |= v != values[k - 1, s]
        if not changed:
            return values[:k]
    return values


@njit(cache=True)
def _walk(
    indptr: IntArray, dst: IntArray, rc: FloatArray, goal: BoolArray, gamma: float,
    start: int, values: FloatArray, budget: int,
) -> IntArray:
    """Follow the argmax forward with ``V_{b−1}``, the budget b dropping by one each step."""
    path = np.empty(budget, dtype=np.int64)
    last = len(values) - 1
    s, n = start, 0
    for t in range(budget):
        if goal[s]:
            break
        e = _best_edge(s, indptr, dst, rc, gamma, values[min(budget - t - 1, last)])[0]
        path[n] = e
        n += 1
        s = dst[e]
    return path[:n]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels, so no request pays for it."""
    indptr = np.array([0, 0, 1], dtype=np.int64)
    dst, rc = np.array([0], dtype=np.int64), np.array([1.0])
    goal = np.array([True, False])
    values = _induction_values(indptr, dst, rc, goal, 1.0, 2)
    _walk(indptr, dst, rc, goal, 1.0, 1, values, 1)
    _dag_values(indptr, dst, rc, goal, 1.0)


def exact(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """The optimal path over the stored graph; raises :class:`NoPathError` if there is none."""
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    h, gamma = int(objective.horizon), float(objective.gamma)
    indptr, dst = graph.indptr, graph.dst
    if graph.levels is not None and graph.max_depth is not None and graph.max_depth <= h:
        method = "dag"
        values = _dag_values(indptr, dst, rc, goal, gamma)[np.newaxis]
        # the DAG bounds the walk; V does not depend on the steps left. Not ``h``: the walk
        # allocates its path up front, and a horizon of 10^10 is a valid request.
        budget = min(h, graph.max_depth)
    else:
        method = "backward-induction"
        if (h + 1) * graph.n_states > MAX_VALUE_TABLE:
            raise SolverLimitError(
                f"horizon {h} × {graph.n_states} states exceeds the exact solver's value "
                f"table of {MAX_VALUE_TABLE} entries on a graph with cycles; lower the horizon",
                limit="horizon",
            )
        values = _induction_values(indptr, dst, rc, goal, gamma, h)
        # V_k only grows with k: the least budget already worth the optimum gives a shortest
        # optimal path (with γ = 1, zero-reward cycles would let ties wander otherwise).
        at_start = values[:, graph.start]
        budget = int(np.argmax(at_start == at_start[-1]))
    if not np.isfinite(values[-1, graph.start]):
        raise NoPathError(
            f"no path of at most {h} steps from the start reaches a goal over the "
            f"{graph.n_edges} edges every term recorded"
        )
    edges = _walk(indptr, dst, rc, goal, gamma, graph.start, values, budget)
    return score_path(
        graph,
        edges,
        objective,
        solver="exact",
        guarantee=GUARANTEE.format(h=h),
        goal=goal,
        stats={
            "method": method,
            # backward passes over the graph: one on a DAG, K for backward induction
            "iterations": 1 if method == "dag" else len(values) - 1,
            "solve_ms": (time.perf_counter() - t0) * 1000.0,
        },
    )
