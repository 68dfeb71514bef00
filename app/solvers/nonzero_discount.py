"""ex-nonzero-discount (paper Algorithms 3–6), sound: BackTrackDAG bounds, then ForwardLookUp.

1. **BackTrackDAG** (:mod:`app.solvers.bounds`): ``LB(s,a) ≤ Q*_c(s,a) ≤ UB(s,a)`` for every
   stored edge, in reverse topological order. With stored rewards the bounds are the exact
   values; with rewards recovered from q they rest on the assumptions the bounds module states
   (MinItr/MaxItr of the visit counts, the sign of the rewards, the training algorithm).
2. **ForwardLookUp**: prune every ``(s,a)`` with ``UB(s,a) < max_a' LB(s,a')`` (strictly, with
   a 1e-10 relative margin for rounding: ties are kept). Sound: such an ``a`` is worse than
   ``a'`` at ``s``, and the path that follows ``argmax Q*_c`` everywhere — an optimal path —
   never takes a pruned action. The surviving start-to-goal paths are counted by a DP over
   the pruned DAG first (so the budget ``max_candidates`` is checked before any enumeration),
   then enumerated depth-first (goals absorbing, lowest action first) and scored by their
   composed return on the graph's rewards; the first best wins.

The horizon: when no path is longer than the horizon the bounds are those of the
unconstrained DAG. When it binds they are indexed by the steps left (``Q*_k``, ``k = 1..H``) and
the pruning at a state depends on how many steps are left there — still sound, and still only
optimal actions survive with stored rewards.

A graph with a cycle is refused (``SolverLimitError``, limit ``cycle``): BackTrackDAG needs an
order of resolution (paper Lemma 3) and this solver implements no cycle-breaking rule; ``exact``
solves graphs with cycles optimally.

``pruned_pct`` is the paper's ``100 × (1 − paths enumerated / paths in the unpruned graph)``,
both counted within the horizon.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import NotRequired, TypedDict  # noqa: UP035

from app.core.graph import AnyInt, FloatArray, Graph, IntArray
from app.core.mdp import TabularMDP
from app.solvers.bounds import (
    TermBounds,
    composed_bounds,
    dag_value_bounds,
    env_facts,
    layered_value_bounds,
    term_reward_bounds,
)
from app.solvers.clock import monotonic
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    SolverTimeout,
    composed_rewards,
    score_path,
)
from app.solvers.spec import ONE_SUCCESSOR, SolverSpec
from app.solvers.work import dynamic_programming, path_length

BoolArray = NDArray[np.bool_]

NAME = "ex-nonzero-discount"
PRUNE_MARGIN = 1e-10
"""Relative margin below which ``UB < max LB`` is not trusted to be a strict inequality."""
MAX_LAYERED = 5_000_000
"""With a binding horizon the bounds are kept per steps left: cap ``H × |E|``."""
MAX_COUNT_WORK = 50_000_000
"""Counting the paths of a graph with cycles costs ``H × |E|``: past this, not counted."""


# --- counting and enumerating paths -----------------------------------------------------------


@njit(nogil=True, cache=True)
def _count_dag(indptr: IntArray, dst: AnyInt, keep: BoolArray, goal: BoolArray) -> FloatArray:
    """Start-to-goal paths from every state over the kept edges of a DAG (goals absorbing)."""
    n = len(indptr) - 1
    count = np.zeros((1, n))
    for s in range(n):
        if goal[s]:
            count[0, s] = 1.0
            continue
        total = 0.0
        for e in range(indptr[s], indptr[s + 1]):
            if keep[e]:
                total += count[0, dst[e]]
        count[0, s] = total
    return count


@njit(nogil=True, cache=True)
def _count_layered(
    indptr: IntArray, dst: AnyInt, keep: BoolArray, goal: BoolArray, horizon: int
) -> FloatArray:
    """Row t: paths of at most t steps to a goal from every state; ``keep[t − 1, e]`` says
    whether edge e may be taken with t steps left (one row for all t if ``keep`` has one)."""
    n = len(indptr) - 1
    count = np.zeros((horizon + 1, n))
    one_row = keep.shape[0] == 1
    for s in range(n):
        if goal[s]:
            count[0, s] = 1.0
    for t in range(1, horizon + 1):
        row = 0 if one_row else t - 1
        changed = False
        for s in range(n):
            if goal[s]:
                count[t, s] = 1.0
                continue
            total = 0.0
            for e in range(indptr[s], indptr[s + 1]):
                if keep[row, e]:
                    total += count[t - 1, dst[e]]
            count[t, s] = total
            changed |= total != count[t - 1, s]
        if not changed and one_row:  # a fixed point: every later row is the same
            for t2 in range(t + 1, horizon + 1):
                count[t2] = count[t]
            break
    return count


@njit(nogil=True, cache=True)
def _count_rolling(
    indptr: IntArray, dst: AnyInt, goal: BoolArray, start: int, horizon: int
) -> float:
    """Paths of at most ``horizon`` steps from ``start`` to a goal over every edge, keeping two
    rows only; stops at a fixed point."""
    n = len(indptr) - 1
    prev = np.zeros(n)
    for s in range(n):
        if goal[s]:
            prev[s] = 1.0
    cur = prev.copy()
    for _ in range(horizon):
        changed = False
        for s in range(n):
            if goal[s]:
                continue
            total = 0.0
            for e in range(indptr[s], indptr[s + 1]):
                total += prev[dst[e]]
            cur[s] = total
            changed |= total != prev[s]
        prev, cur = cur, prev
        if not changed:
            break
    return float(prev[start])


def count_paths(graph: Graph, goal: BoolArray, horizon: int) -> float | None:
    """Start-to-goal paths of at most ``horizon`` steps over every stored edge (goals
    absorbing), as a float (exact below 2^53); ``None`` if counting would cost too much."""
    if graph.is_dag and graph.max_depth is not None and graph.max_depth <= horizon:
        keep = np.ones(graph.n_edges, dtype=bool)
        return float(_count_dag(graph.indptr, graph.dst, keep, goal)[0, graph.start])
    h = horizon if graph.max_depth is None else min(horizon, graph.max_depth)
    if (h + 1) * max(graph.n_edges, graph.n_states) > MAX_COUNT_WORK:
        return None
    return _count_rolling(graph.indptr, graph.dst, goal, graph.start, h)


CLOCK_EVERY = 1 << 14
"""Enumeration steps between two looks at the clock (a look, without the GIL, costs tens of
nanoseconds; the steps between two, some tens of microseconds)."""


@njit(nogil=True, cache=True)
def _enumerate(
    indptr: IntArray, dst: AnyInt, rc: FloatArray, goal: BoolArray, gamma: float,
    start: int, keep: BoolArray, count: FloatArray, depth_cap: int, layered: bool,
    time_left: float = np.inf,
) -> tuple[IntArray, float, int]:
    """Every start-to-goal path over the kept edges, depth first, lowest edge first; returns
    the first best path, its return and how many paths were scored. Only edges into states
    from which a kept path reaches a goal in the steps left are followed, so every leaf is a
    candidate and the work is O(candidates × depth). Once ``time_left`` seconds have passed
    it stops and returns ``found = -1`` (the clock is read without the GIL)."""
    best_path = np.empty(0, dtype=np.int64)
    if goal[start]:
        return best_path, 0.0, 1
    steps = 0
    end = monotonic() + time_left if time_left < np.inf else np.inf
    path = np.empty(depth_cap + 1, dtype=np.int64)
    states = np.empty(depth_cap + 1, dtype=np.int64)
    ptr = np.empty(depth_cap + 1, dtype=np.int64)
    prefix = np.empty(depth_cap + 2)
    discount = np.empty(depth_cap + 2)
    best = -np.inf
    found = 0
    depth = 0
    states[0], ptr[0], prefix[0], discount[0] = start, indptr[start], 0.0, 1.0
    while depth >= 0:
        steps += 1
        if steps % CLOCK_EVERY == 0 and end < np.inf and monotonic() > end:
            return best_path, best, -1
        s = states[depth]
        e = ptr[depth]
        left = depth_cap - depth  # steps left before taking this edge
        if e == indptr[s + 1] or left == 0:
            depth -= 1
            continue
        ptr[depth] = e + 1
        row = left - 1 if layered else 0
        d = dst[e]
        if not keep[row, e] or count[row if layered else 0, d] == 0.0:
            continue
        ret = prefix[depth] + discount[depth] * rc[e]
        path[depth] = e
        if goal[d]:
            found += 1
            if ret > best:
                best = ret
                best_path = path[: depth + 1].copy()
            continue
        depth += 1
        states[depth], ptr[depth] = d, indptr[d]
        prefix[depth], discount[depth] = ret, discount[depth - 1] * gamma
    return best_path, best, found


@njit(nogil=True, cache=True)
def _prune(
    indptr: IntArray, qlo: FloatArray, qhi: FloatArray, goal: BoolArray, margin: float
) -> BoolArray:
    """ForwardLookUp's test per row: keep ``(s,a)`` unless ``UB(s,a) < max_a' LB(s,a')``, with
    a relative margin; edges into no goal and edges out of goals are not kept."""
    rows, n_edges = qlo.shape
    keep = np.zeros((rows, n_edges), dtype=np.bool_)
    n = len(indptr) - 1
    for k in range(rows):
        for s in range(n):
            if goal[s]:
                continue
            best = -np.inf
            for e in range(indptr[s], indptr[s + 1]):
                best = max(best, qlo[k, e])
            cut = best - margin * max(1.0, abs(best)) if best > -np.inf else -np.inf
            for e in range(indptr[s], indptr[s + 1]):
                keep[k, e] = qhi[k, e] > -np.inf and not qhi[k, e] < cut
    return keep


# --- the analysis: bounds, pruning, counts ----------------------------------------------------


@dataclass(frozen=True)
class Analysis:
    """What BackTrackDAG and ForwardLookUp's pruning found, before any enumeration."""

    terms: tuple[TermBounds, ...]
    rc_lo: FloatArray
    rc_hi: FloatArray
    q_lo: FloatArray
    """``[rows, E]``: one row if the horizon does not bind, else row ``k − 1`` for k steps
    left (``k = 1..H``)."""
    q_hi: FloatArray
    keep: BoolArray
    """``[rows, E]``: the edges ForwardLookUp keeps."""
    layered: bool
    depth_cap: int
    """The most steps a candidate path can take."""
    counts: FloatArray
    """Surviving paths to a goal from every state (row by steps left if ``layered``)."""
    survivors: float
    total: float
    """Start-to-goal paths in the unpruned graph, within the horizon."""

    @property
    def exact_bounds(self) -> bool:
        return all(t.kind == "stored" for t in self.terms)


def analyse(
    graph: Graph, objective: Objective, env: TabularMDP | None = None,
    *, rc: FloatArray | None = None, goal: BoolArray | None = None,
) -> Analysis:
    """Bounds and pruning for ``objective`` on a DAG (raises on a graph with cycles)."""
    if graph.levels is None or graph.max_depth is None:
        raise SolverLimitError(
            "the stored subgraph reachable from the start has a cycle, and ex-nonzero-discount "
            "needs a DAG: BackTrackDAG has no order in which to resolve the bounds on a cycle "
            "(paper Lemma 3). Use solver 'exact', which is optimal on graphs with cycles.",
            limit="cycle",
        )
    goal = objective.goal_mask(graph) if goal is None else goal
    rc = composed_rewards(graph, objective) if rc is None else rc
    gamma, horizon = float(objective.gamma), int(objective.horizon)
    facts = env_facts(graph, env) if any(graph.stats.recovered) else None
    terms = tuple(term_reward_bounds(graph, i, goal, facts) for i in range(graph.n_terms))
    if all(t.kind == "stored" for t in terms):
        rc_lo = rc_hi = rc
    else:
        rc_lo, rc_hi = composed_bounds(objective.weights, list(terms))
    indptr, dst = graph.indptr, graph.dst
    layered = graph.max_depth > horizon
    if layered:
        if horizon * graph.n_edges > MAX_LAYERED:
            raise SolverLimitError(
                f"the horizon {horizon} binds (a path of {graph.max_depth} steps exists), and "
                f"bounds per steps left over {graph.n_edges} edges exceed "
                f"{MAX_LAYERED} entries; lower the horizon or use solver 'exact'",
                limit="horizon",
            )
        q_lo, q_hi = layered_value_bounds(indptr, dst, rc_lo, rc_hi, goal, gamma, horizon)
        depth_cap = horizon
    else:
        lo1, hi1 = dag_value_bounds(indptr, dst, rc_lo, rc_hi, goal, gamma)
        q_lo, q_hi = lo1[np.newaxis], hi1[np.newaxis]
        depth_cap = graph.max_depth
    keep = _prune(indptr, q_lo, q_hi, goal, PRUNE_MARGIN)
    everything = np.ones((1, graph.n_edges), dtype=bool)
    if layered:
        counts = _count_layered(indptr, dst, keep, goal, horizon)
        total = _count_layered(indptr, dst, everything, goal, horizon)[horizon, graph.start]
        survivors = counts[horizon, graph.start]
    else:
        counts = _count_dag(indptr, dst, keep[0], goal)
        total = _count_dag(indptr, dst, everything[0], goal)[0, graph.start]
        survivors = counts[0, graph.start]
    return Analysis(
        terms=terms, rc_lo=rc_lo, rc_hi=rc_hi, q_lo=q_lo, q_hi=q_hi, keep=keep,
        layered=layered, depth_cap=depth_cap, counts=counts, survivors=float(survivors),
        total=float(total),
    )


def _count_text(x: float) -> str:
    return str(int(x)) if x < 2**53 else f"{x:.3g}"


def _guarantee(graph: Graph, analysis: Analysis, horizon: int) -> str:
    if analysis.exact_bounds:
        return (
            f"optimal over the stored graph (paths of at most {horizon} steps from the start "
            "to a goal): with stored rewards BackTrackDAG's bounds are the exact composed "
            "values, so ForwardLookUp prunes only actions worse than their state's best (ties "
            "kept) and every surviving path was scored"
        )
    notes = "; ".join(
        f"term {i}: {t.note}" for i, t in enumerate(analysis.terms) if t.kind != "stored"
    )
    return (
        "optimal for the rewards recovered from q among the paths that survive pruning; no "
        "optimality for the true rewards is claimed, but the pruning is sound for them under "
        f"these assumptions — {notes} — so a path optimal for the true rewards is never "
        "pruned (unbounded terms prune nothing they touch)"
    )


def ex_nonzero_discount(
    graph: Graph, objective: Objective, options: SolverOptions | None = None
) -> Solution:
    """Bound, prune, enumerate the survivors, return the best by composed return."""
    t0 = time.perf_counter()
    options = options or SolverOptions()
    goal = objective.goal_mask(graph)
    rc = composed_rewards(graph, objective)
    env = options.env if isinstance(options.env, TabularMDP) else None
    analysis = analyse(graph, objective, env, rc=rc, goal=goal)
    h = int(objective.horizon)
    if analysis.survivors == 0:
        raise NoPathError(
            f"no path of at most {h} steps from the start reaches a goal over the "
            f"{graph.n_edges} edges every term recorded"
        )
    if analysis.survivors > options.max_candidates:
        raise SolverLimitError(
            f"{_count_text(analysis.survivors)} start-to-goal paths survive pruning (of "
            f"{_count_text(analysis.total)} in the stored graph), more than the enumeration "
            f"budget max_candidates = {options.max_candidates}; raise max_candidates or use "
            "solver 'exact'",
            limit="max_candidates",
        )
    options.check_deadline(NAME, "bounding and pruning")
    edges, _best, found = _enumerate(
        graph.indptr, graph.dst, rc, goal, float(objective.gamma), graph.start,
        analysis.keep, analysis.counts, analysis.depth_cap, analysis.layered,
        np.inf if options.deadline is None else options.deadline - time.monotonic(),
    )
    if found == -1:
        raise SolverTimeout(NAME, f"enumerating {_count_text(analysis.survivors)} paths")
    if found != int(analysis.survivors):  # the DP and the DFS disagree: a bug, not a request
        raise AssertionError(f"{NAME}: counted {analysis.survivors} paths, enumerated {found}")
    # the widest row: the only one, or H steps left (none when H = 0)
    kept = analysis.keep[-1] if len(analysis.keep) else np.zeros(graph.n_edges, dtype=bool)
    live = np.isfinite(analysis.q_hi[-1]) if len(analysis.q_hi) else kept.copy()
    live &= ~goal[graph.src_of(np.arange(graph.n_edges))]
    stats: dict[str, float | int | str | bool | None] = {
        "method": "bounds-and-enumeration",
        "candidates": found,
        "paths_total": analysis.total if analysis.total >= 2**53 else int(analysis.total),
        "pruned_pct": 100.0 * (1.0 - found / analysis.total),
        "pruned_edges": int((live & ~kept).sum()),
        "bounds": "stored-rewards" if analysis.exact_bounds else "inferred-from-q",
        "horizon_binds": analysis.layered,
        "solve_ms": 0.0,
    }
    if not analysis.exact_bounds:
        finite = np.isfinite(analysis.rc_lo) & np.isfinite(analysis.rc_hi)
        stats["bounded_edges_pct"] = 100.0 * float(finite.mean()) if len(finite) else 100.0
    stats["solve_ms"] = (time.perf_counter() - t0) * 1000.0
    return score_path(
        graph, edges, objective, solver=NAME, guarantee=_guarantee(graph, analysis, h),
        stats=stats, goal=goal,
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels, so no request pays for it."""
    indptr = np.array([0, 0, 1], dtype=np.int64)
    dst, rc = np.array([0], dtype=np.int32), np.array([1.0])  # a build's dst
    goal = np.array([True, False])
    lo, hi = dag_value_bounds(indptr, dst, rc, rc, goal, 1.0)
    layered_value_bounds(indptr, dst, rc, rc, goal, 1.0, 1)
    keep = _prune(indptr, lo[np.newaxis], hi[np.newaxis], goal, PRUNE_MARGIN)
    counts = _count_dag(indptr, dst, keep[0], goal)
    _count_layered(indptr, dst, keep, goal, 1)
    _count_rolling(indptr, dst, goal, 1, 1)
    _enumerate(indptr, dst, rc, goal, 1.0, 1, keep, counts, 1, False)
    _enumerate(indptr, dst, rc, goal, 1.0, 1, keep, counts, 1, False, 1.0)
    assert math.isfinite(float(counts[0, 1]))


def enumeration(graph: Graph, objective: Objective, options: SolverOptions) -> int:
    """Its work estimate: the bounds' dynamic programming, then up to ``max_candidates`` paths
    walked."""
    return (dynamic_programming(graph, objective, options)
            + options.max_candidates * path_length(graph, int(objective.horizon)))


@with_config(ConfigDict(extra="forbid"))
class NonzeroDiscountStats(TypedDict):
    method: str
    candidates: int
    paths_total: int | float
    pruned_pct: float
    pruned_edges: int
    bounds: str
    """``stored-rewards`` or ``inferred-from-q``."""
    horizon_binds: bool
    bounded_edges_pct: NotRequired[float]
    """With bounds inferred from q: the share of edges whose reward bounds are finite."""
    solve_ms: float


# it tightens its visit-count bounds with the env's transitions
SPEC = SolverSpec(NAME, ex_nonzero_discount, reads_q=False, needs_env=True,
                  stats=NonzeroDiscountStats, warm_up=warm_up, reproduce=True, work=enumeration,
                  work_knob="max_candidates",
                  deterministic_only=f"{ONE_SUCCESSOR} (paper Alg. 3–6: BackTrackDAG bounds and "
                                     "ForwardLookUp enumerate paths, and a policy under slip is "
                                     "not a path)")
