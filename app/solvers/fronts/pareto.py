"""The Pareto front over the stored graph, by multi-objective dynamic programming.

Each term is one objective. ``F_k(s)`` is the set of Pareto-optimal return vectors
``Σ_t γ^t r(s_t, a_t)`` of the paths of at most ``k`` steps from ``s`` that end on entering a
goal (goals are absorbing: ``F_k(goal) = {0}``):

    F_0(s) = ∅ (s not a goal),    F_k(s) = ND( ⋃_{(s, a, s')} r(s, a) + γ · F_{k−1}(s') )

where ND keeps the vectors no other weakly dominates. The front is ``F_H(start)``. It is exact
on the stored graph: a vector left out of ``F_k(s')`` is dominated by one kept, and adding the
same ``r + γ·`` to both keeps the order, so no Pareto-optimal path is lost by pruning early.

- On a DAG whose longest path fits the horizon, one backward pass over the states in reverse
  topological order (the graph's numbering) gives ``F(s)`` from its successors' sets.
- Otherwise the recursion runs over (state, steps left), recomputing ``F_k(s)`` only where a
  successor's set changed at ``k − 1``, and stops at the first ``k`` where nothing changed:
  every later set is the same.

Vectors equal within a relative 1e-9 count as one (the first found, on the shortest path, then
the lowest edge), and a vector another is within 1e-9 of on every objective is dominated: the
same return reached along two paths in a different order of additions differs in the last bit.
Every kept vector remembers the edge and the successor's vector it came from, so each point of
the front comes with its path. The kernels are compiled with numba.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.graph import AnyInt, FloatArray, Graph, IntArray
from app.solvers.clock import monotonic
from app.solvers.common import NoPathError, Objective, Policy, SolverLimitError

BoolArray = NDArray[np.bool_]

REL_TOL = 1e-9
"""Two return vectors within this relative distance on every objective are one."""

DONE, NO_PATH, OVER_CAP, OVER_TIME = 0, 1, 2, 3

WORK_PER_VECTOR = 64
"""Units of work the program may do per vector it may store: the store holds at most
``max_work // WORK_PER_VECTOR`` vectors, so its memory is bounded by the same setting."""

CLOCK_EVERY = 1 << 16
"""Units of work between two looks at the clock (tens of nanoseconds each)."""


@njit(nogil=True, cache=True)
def _weakly_dominates(a: FloatArray, b: FloatArray, tol: float) -> bool:
    """``a ≥ b`` on every objective, within ``tol`` relative to their size."""
    for i in range(a.shape[0]):  # noqa: SIM110 (numba compiles loops, not generators)
        if a[i] < b[i] - tol * max(1.0, abs(a[i]), abs(b[i])):
            return False
    return True


@njit(nogil=True, cache=True)
def _grow(arr: FloatArray, need: int) -> FloatArray:
    if need <= arr.shape[0]:
        return arr
    out = np.empty((max(2 * arr.shape[0], need), arr.shape[1]), dtype=arr.dtype)
    out[: arr.shape[0]] = arr
    return out


@njit(nogil=True, cache=True)
def _grow_int(arr: IntArray, need: int) -> IntArray:
    if need <= arr.shape[0]:
        return arr
    out = np.empty(max(2 * arr.shape[0], need), dtype=arr.dtype)
    out[: arr.shape[0]] = arr
    return out


@njit(nogil=True, cache=True)
def _pareto(
    indptr: IntArray, dst: AnyInt, reward: FloatArray, goal: BoolArray, gamma: float,
    horizon: int, start: int, one_pass: bool, max_vectors: int, max_work: int, tol: float,
    time_left: float,
) -> tuple[int, FloatArray, IntArray, IntArray, IntArray, int, int, int, int]:
    """Returns ``(status, values, edge, child, start_ids, layers, stored, candidates, work)``:
    ``values[i]`` a stored vector, reached by ``edge[i]`` then ``child[i]`` (``-1`` at a goal);
    ``start_ids`` the front's entries. ``one_pass``: the DAG pass (the graph's state ids are a
    reverse topological order); else the (state, steps left) recursion.

    ``work`` counts what the program spends: one unit a state visited in a layer, an out-edge
    scanned, a candidate vector formed, a dominance check of two vectors. A step that would
    take it past ``max_work`` is not done: the program stops with ``OVER_CAP`` (``work`` is
    what was done, never more than the cap); past ``time_left`` seconds (the clock read
    every :data:`CLOCK_EVERY` units) with ``OVER_TIME``."""
    m, _ = reward.shape
    n = indptr.shape[0] - 1
    end = monotonic() + time_left if time_left < np.inf else np.inf
    next_clock = CLOCK_EVERY
    # every goal's {0} is stored before the pass: the store starts with room for all of them
    cap = max(1024, int(np.count_nonzero(goal)))
    values = np.empty((cap, m))
    edge = np.empty(cap, dtype=np.int64)
    child = np.empty(cap, dtype=np.int64)
    length = np.empty(cap, dtype=np.int64)
    stored = 0
    # each state's current set: a range of the store
    first = np.zeros(n, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    changed = np.zeros(n, dtype=np.bool_)
    for s in range(n):
        if goal[s]:
            values[stored] = 0.0
            edge[stored], child[stored], length[stored] = -1, -1, 0
            first[s], count[s] = stored, 1
            changed[s] = True
            stored += 1
    cand_v = np.empty((64, m))
    cand_e = np.empty(64, dtype=np.int64)
    cand_c = np.empty(64, dtype=np.int64)
    cand_l = np.empty(64, dtype=np.int64)
    kept = np.empty(64, dtype=np.int64)
    candidates = work = 0
    layers = 1 if one_pass else 0
    steps = 1 if one_pass else horizon
    for _k in range(steps):
        if not one_pass:
            layers += 1
        new_first = first.copy()
        new_count = count.copy()
        new_changed = np.zeros(n, dtype=np.bool_)
        any_change = False
        for s in range(n):
            # a state and its out-edges, twice (the dirty check, the count); each step's
            # work is checked against the cap before it is done
            step = 1 + 2 * (indptr[s + 1] - indptr[s])
            if work + step > max_work:
                return (OVER_CAP, values[:stored], edge[:stored], child[:stored],
                        np.empty(0, dtype=np.int64), layers, stored, candidates, work)
            work += step
            if work >= next_clock:
                next_clock = work + CLOCK_EVERY
                if end < np.inf and monotonic() > end:
                    return (OVER_TIME, values[:stored], edge[:stored], child[:stored],
                            np.empty(0, dtype=np.int64), layers, stored, candidates, work)
            if goal[s]:
                continue
            if not one_pass:
                dirty = False
                for e in range(indptr[s], indptr[s + 1]):
                    if changed[dst[e]]:
                        dirty = True
                        break
                if not dirty:
                    continue
            # gather r + γ·F(s') over the out-edges, shortest first, then lowest edge
            c = 0
            for e in range(indptr[s], indptr[s + 1]):
                c += count[dst[e]]
            if c == 0:
                continue
            candidates += c
            if c > max_vectors or work + c > max_work:
                return (OVER_CAP, values[:stored], edge[:stored], child[:stored],
                        np.empty(0, dtype=np.int64), layers, stored, candidates, work)
            work += c
            if c > cand_v.shape[0]:
                cand_v = np.empty((2 * c, m))
                cand_e = np.empty(2 * c, dtype=np.int64)
                cand_c = np.empty(2 * c, dtype=np.int64)
                cand_l = np.empty(2 * c, dtype=np.int64)
                kept = np.empty(2 * c, dtype=np.int64)
            j = 0
            for e in range(indptr[s], indptr[s + 1]):
                d = dst[e]
                for i in range(first[d], first[d] + count[d]):
                    for t in range(m):
                        cand_v[j, t] = reward[t, e] + gamma * values[i, t]
                    cand_e[j], cand_c[j], cand_l[j] = e, i, length[i] + 1
                    j += 1
            order = np.argsort(cand_l[:c] * (indptr[n] + 1) + cand_e[:c], kind="mergesort")
            nk = 0
            for oi in range(c):
                x = order[oi]
                # at most 2·nk checks: against the kept, then the kept against it
                if work + 2 * nk > max_work:
                    return (OVER_CAP, values[:stored], edge[:stored], child[:stored],
                            np.empty(0, dtype=np.int64), layers, stored, candidates, work)
                work += 2 * nk
                if work >= next_clock:
                    next_clock = work + CLOCK_EVERY
                    if end < np.inf and monotonic() > end:
                        return (OVER_TIME, values[:stored], edge[:stored], child[:stored],
                                np.empty(0, dtype=np.int64), layers, stored, candidates, work)
                beaten = False
                for q in range(nk):
                    if _weakly_dominates(cand_v[kept[q]], cand_v[x], tol):
                        beaten = True
                        break
                if beaten:
                    continue
                w = 0
                for q in range(nk):
                    if not _weakly_dominates(cand_v[x], cand_v[kept[q]], tol):
                        kept[w] = kept[q]
                        w += 1
                kept[w] = x
                nk = w + 1
            # in the order they were gathered (edge, then successor's entry): deterministic
            kept[:nk].sort()
            sames = nk == count[s]
            if sames and not one_pass:
                for q in range(nk):
                    x = kept[q]
                    for t in range(m):
                        if cand_v[x, t] != values[first[s] + q, t]:
                            sames = False
                            break
                    if not sames:
                        break
            if sames and not one_pass:
                continue
            if stored + nk > max_vectors:
                return (OVER_CAP, values[:stored], edge[:stored], child[:stored],
                        np.empty(0, dtype=np.int64), layers, stored, candidates, work)
            values = _grow(values, stored + nk)
            edge = _grow_int(edge, stored + nk)
            child = _grow_int(child, stored + nk)
            length = _grow_int(length, stored + nk)
            for q in range(nk):
                x = kept[q]
                values[stored + q] = cand_v[x]
                edge[stored + q], child[stored + q] = cand_e[x], cand_c[x]
                length[stored + q] = cand_l[x]
            if one_pass:  # later states read this one's set in the same pass
                first[s], count[s] = stored, nk
            else:
                new_first[s], new_count[s] = stored, nk
                new_changed[s] = True
                any_change = True
            stored += nk
        if not one_pass:
            first, count, changed = new_first, new_count, new_changed
            if not any_change:
                break
    ids = np.arange(first[start], first[start] + count[start])
    status = DONE if count[start] > 0 else NO_PATH
    return (status, values[:stored], edge[:stored], child[:stored], ids, layers, stored,
            candidates, work)


def least_work(n_states: int, n_edges: int) -> int:
    """The work of the kernel's first pass over the states, which every front does (a state
    each, its out-edges twice): a floor the graph's shape decides before any of it."""
    return n_states + 2 * n_edges


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels."""
    indptr = np.array([0, 0, 1], dtype=np.int64)
    dst, reward = np.array([0], dtype=np.int32), np.array([[1.0], [2.0]])  # a build's
    goal = np.array([True, False])
    for one_pass in (True, False):
        _pareto(indptr, dst, reward, goal, 1.0, 2, 1, one_pass, 100, 6400, REL_TOL, np.inf)


@dataclass(frozen=True)
class FrontPoint:
    """One point of a front: its per-term returns and a path that attains them."""

    returns: tuple[float, ...]
    edges: IntArray
    """Edge indices into the graph, from the start."""
    weight: tuple[float, ...] | None = None
    """A weight vector at which it is optimal (convex fronts)."""
    policy: Policy | None = None
    """A stochastic model's point: the policy whose expected returns these are (``edges``:
    one rollout of it, outcome indices)."""


@dataclass(frozen=True)
class Front:
    points: tuple[FrontPoint, ...]
    kind: str
    guarantee: str
    stats: dict[str, float | int | str | bool | None] = field(default_factory=dict)


PARETO_GUARANTEE = (
    "exact over the stored graph: every Pareto-optimal vector of per-term returns of a path of "
    "at most {h} steps from the start that ends on entering a goal, over the edges every term "
    "recorded, each with such a path (vectors equal within a relative 1e-9 are one)"
)


def pareto_front(
    graph: Graph, objective: Objective, *, max_points: int, max_work: int,
    deadline: float | None = None,
) -> Front:
    """Every Pareto-optimal return vector (``objective.weights`` are not used). Raises
    :class:`NoPathError` if no path reaches a goal, :class:`SolverLimitError` past a cap —
    ``limit`` ``max_front_work`` (``max_work`` units of the kernel's work, or a 64th of them
    in stored vectors), ``solver_timeout`` (past ``deadline``, a :func:`time.monotonic`
    instant) or ``max_points`` — never a partial front."""
    t0 = time.perf_counter()
    goal = objective.goal_mask(graph)
    h = int(objective.horizon)
    one_pass = bool(graph.is_dag and graph.max_depth is not None and graph.max_depth <= h)
    time_left = np.inf if deadline is None else max(deadline - time.monotonic(), 0.0)
    max_vectors = max(max_work // WORK_PER_VECTOR, 1)
    status, values, edge, child, ids, layers, stored, candidates, work = _pareto(
        graph.indptr, graph.dst, np.ascontiguousarray(graph.reward), goal,
        float(objective.gamma), h, graph.start, one_pass, max_vectors, max_work, REL_TOL,
        time_left,
    )
    done = (f"after {work} units of work (a unit: a state visited at one number of steps "
            f"left, an edge scanned, a candidate vector formed, a dominance check), "
            f"{stored} return vectors stored over {layers} layers of steps left")
    advice = ("ask for fewer objectives (terms), a shorter horizon, or kind 'convex' (the "
              "convex coverage set, whose work grows with its corner weights, not with every "
              "trade-off)")
    if status == OVER_CAP:
        raise SolverLimitError(
            f"the Pareto front's dynamic program reached its work cap, QSTORE_MAX_FRONT_WORK "
            f"= {max_work} units (and at most {max_vectors} stored vectors), {done}: "
            f"{advice}, or raise the setting", limit="max_front_work", cap=max_work, work=work)
    if status == OVER_TIME:
        raise SolverLimitError(
            f"the Pareto front's dynamic program ran out of its time budget "
            f"(QSTORE_SOLVER_TIMEOUT) {done}: {advice}", limit="solver_timeout", work=work)
    if status == NO_PATH:
        raise NoPathError(
            f"no path of at most {h} steps from the start reaches a goal over the "
            f"{graph.n_edges} edges every term recorded")
    if len(ids) > max_points:
        raise SolverLimitError(
            f"the Pareto front has {len(ids)} points, more than max_points = {max_points}: "
            "ask for a larger max_points (up to QSTORE_MAX_FRONT_POINTS), fewer objectives or "
            "a shorter horizon", limit="max_points")
    points = tuple(FrontPoint(returns=tuple(values[i].tolist()), edges=_path(edge, child, int(i)))
                   for i in ids)
    return Front(
        points=points, kind="pareto", guarantee=PARETO_GUARANTEE.format(h=h),
        stats={"method": "dag" if one_pass else "backward-induction", "layers": int(layers),
               "vectors_stored": int(stored), "candidates": int(candidates),
               "work": int(work), "solve_ms": (time.perf_counter() - t0) * 1000.0},
    )


def _path(edge: IntArray, child: IntArray, i: int) -> IntArray:
    out = []
    while edge[i] >= 0:
        out.append(int(edge[i]))
        i = int(child[i])
    return np.asarray(out, dtype=np.int64)
