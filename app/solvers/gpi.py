"""gpi: generalized policy improvement (Barreto et al., 2017) over the source policies of
:mod:`app.solvers.transfer`, each evaluated on the composed reward.

On a deterministic graph (:func:`gpi`) each source policy is evaluated exactly over the stored
graph (:func:`evaluate_policy`), and the walk from the start takes ``argmax_a max_i Q_c^{π_i}(s,
a)`` with the steps left counted. On a stochastic model (:func:`gpi_stochastic`) the same on the
estimated P̂: ``π(s, k) = argmax_a max_i Q_k^{π_i}(s, a)`` with ``Q_k^{π_i}(s, a) = R̂_c(s, a) +
γ·Σ_s' P̂·V_{k−1}^{π_i}(s')``, which by the GPI theorem (finite-horizon form) is worth at least
every source at every state and steps left; its policy is answered as every stochastic one is
(:func:`~app.solvers.policy_table.answer`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import NotRequired, TypedDict  # noqa: UP035

from app.core.graph import FloatArray, Graph, IntArray, _gather
from app.core.graph_stochastic import StochasticGraph
from app.solvers import policy_table
from app.solvers.common import (
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    composed_rewards,
    score_path,
)
from app.solvers.policy_table import (
    PolicyStats,
    answer,
    choice_value,
    grow_rows,
    max_rows,
    one_pass,
    rows_limit,
    warm_up_model,
)
from app.solvers.spec import SolverSpec
from app.solvers.transfer import (
    best_source,
    greedy_policies,
    source_policies,
    source_returns,
    source_rollouts,
    source_stats,
)

BoolArray = NDArray[np.bool_]
NEVER = np.iinfo(np.int64).max
"""Steps to a goal of a state whose policy never reaches one."""

MAX_GPI_STEPS = 1_000_000
"""GPI walks its path one step at a time; with cycles and a huge horizon it may loop that long."""

GUARANTEE = (
    "at least as good as every source policy: generalized policy improvement over the {m} "
    "terms' greedy policies, each evaluated on the composed reward over the stored graph, "
    "reaches a goal within {h} steps whenever one of them does, with a return at least that of "
    "each one that does; not optimal in general"
)


@dataclass(frozen=True)
class PolicyValues:
    """A source policy evaluated on the composed reward over the stored graph."""

    value: FloatArray
    """``[n_states]``: the composed return of following the policy until it enters a goal."""
    steps: IntArray
    """``[n_states]``: how many steps that takes; :data:`NEVER` where it never does."""


def evaluate_policy(graph: Graph, policy: IntArray, rc: FloatArray, goal: BoolArray,
                    gamma: float) -> PolicyValues:
    """Exact evaluation of a deterministic policy: a breadth-first pass back from the goals
    over the policy's own edges, ``V(s) = r_c(s, π(s)) + γ·V(s')``, ``O(|S|)``.

    With at most ``k`` steps left, the policy's value at ``s`` is ``value[s]`` if
    ``steps[s] ≤ k`` and ``−∞`` otherwise: a path must end at a goal within the horizon, so
    a policy that hits a dead end, loops, or needs more steps than are left is worth ``−∞``.
    """
    n = graph.n_states
    value = np.full(n, -np.inf)
    steps = np.full(n, NEVER, dtype=np.int64)
    value[goal], steps[goal] = 0.0, 0
    if graph.n_edges == 0:
        return PolicyValues(value, steps)
    succ = np.where(policy >= 0, graph.dst[np.maximum(policy, 0)], -1)
    succ[goal] = -1  # goals are absorbing
    srcs = np.flatnonzero(succ >= 0)
    order = np.argsort(succ[srcs], kind="stable")
    srcs = srcs[order]
    ptr = np.searchsorted(succ[srcs], np.arange(n + 1)).astype(np.int64)
    frontier = np.flatnonzero(goal)
    while len(frontier):
        # a state has one successor, so it is reached from exactly one frontier, once
        pred = _gather(ptr, srcs, frontier)
        value[pred] = rc[policy[pred]] + gamma * value[succ[pred]]
        steps[pred] = steps[succ[pred]] + 1
        frontier = pred
    return PolicyValues(value, steps)


def gpi(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """Act by ``argmax_a max_i Q_c^{π_i}(s, a)``, with ``Q_c^{π_i}(s, a) = r_c(s, a) +
    γ·V_c^{π_i}(s')`` and ``V`` counted with the steps left (see :func:`evaluate_policy`).

    By the GPI theorem (here in its finite-horizon form, ``−∞`` for "no goal in time"), the
    resulting policy's value at every state and number of steps left is at least every source
    policy's. GPI scores every action, not only the sources' own, so it can reach a goal where
    no source does from the start (one source may from a successor). Only if no action at the
    start has a finite ``Q`` (no successor from which any source reaches a goal in time) is
    there nothing to improve on: GPI then returns the best source rollout, as
    :func:`~app.solvers.transfer.transfer` does, with ``stats["fallback"] = "transfer"``.
    """
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    gamma, h = float(objective.gamma), int(objective.horizon)
    policies = greedy_policies(graph)
    m = graph.n_terms
    evaluated = [evaluate_policy(graph, policies[i], rc, goal, gamma) for i in range(m)]
    value = np.vstack([pv.value for pv in evaluated])
    steps = np.vstack([pv.steps for pv in evaluated])

    def best_edge(s: int, left: int) -> tuple[int, int, float]:
        """The edge out of ``s`` and the source whose ``Q`` is the highest with ``left``
        steps left; ``(-1, -1, −∞)`` if no source reaches a goal in time from any successor."""
        e0, e1 = int(graph.indptr[s]), int(graph.indptr[s + 1])
        if e0 == e1:
            return -1, -1, -np.inf
        d = graph.dst[e0:e1]
        # clamped: a horizon past 2^63 must not make NEVER look reachable
        feasible = steps[:, d] <= min(left, NEVER - 1) - 1
        # masked before multiplying: with γ = 0, 0·−∞ would be NaN
        q = np.where(feasible, rc[e0:e1] + gamma * np.where(feasible, value[:, d], 0.0),
                     -np.inf)
        flat = int(np.argmax(q.max(axis=0)))  # ties: the lowest action
        src = int(np.argmax(q[:, flat]))  # ties: the lowest term
        return e0 + flat, src, float(q[src, flat])

    s, edges, used = graph.start, [], []
    limit = h if graph.max_depth is None else min(h, graph.max_depth)
    if not goal[s] and best_edge(s, h)[2] == -np.inf:
        rollouts = source_rollouts(graph, objective)
        best = best_source(rollouts)
        return replace(
            rollouts[best],
            solver="gpi",
            guarantee=GUARANTEE.format(m=m, h=h),
            stats={**source_stats(graph, rollouts, best), "method": "gpi",
                   "fallback": "transfer", "solve_ms": (time.perf_counter() - t0) * 1000.0},
        )
    for t in range(min(limit, MAX_GPI_STEPS)):
        if goal[s]:
            break
        e, src, q = best_edge(s, h - t)
        # by the GPI theorem a finite value at the start stays finite along the walk
        assert e >= 0 and q > -np.inf, "gpi: lost every source policy's way to a goal"
        edges.append(e)
        used.append(src)
        s = int(graph.dst[e])
    else:
        if not goal[s] and limit > MAX_GPI_STEPS:
            raise SolverLimitError(
                f"gpi walked {MAX_GPI_STEPS} steps without reaching a goal on a graph with "
                f"cycles; lower the horizon ({h})", limit="horizon",
            )
    return score_path(
        graph, edges, objective, solver="gpi", guarantee=GUARANTEE.format(m=m, h=h),
        goal=goal,
        stats={
            "method": "gpi",
            "sources": m,
            "sources_reaching_goal": int((steps[:, graph.start] <= h).sum()),
            "sources_used": len(set(used)),
            "candidates": m,
            "solve_ms": (time.perf_counter() - t0) * 1000.0,
        },
    )


# --- on a stochastic model ---------------------------------------------------------------

STOCHASTIC_GUARANTEE = (
    "at least as good as every source policy: generalized policy improvement over the {m} "
    "terms' greedy policies, each evaluated exactly on the composed reward under the estimated "
    "model P̂, has an expected return over at most {{h}} steps at least each one's whose value "
    "is known; not optimal in general; its least-visited (s, a) was recorded {{v}}"
)


@njit(nogil=True, cache=True)
def _gpi_choice(s: int, indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray,
                rc: FloatArray, gamma: float, v: FloatArray) -> int:
    """``argmax_c max_i Q^{π_i}(s, c)`` with the sources' values ``v[i]`` of the step after;
    ties to the lowest action; ``-1`` if every one is ``−∞``."""
    best_c, best_q = -1, -np.inf
    for c in range(indptr[s], indptr[s + 1]):
        for i in range(v.shape[0]):
            q = choice_value(c, outptr, dst, prob, rc, gamma, v[i])
            if q > best_q:
                best_c, best_q = c, q
    return best_c


@njit(nogil=True, cache=True)
def _source_value(s: int, c: int, outptr: IntArray, dst: IntArray, prob: FloatArray,
                  rc: FloatArray, gamma: float, v: FloatArray) -> float:
    return -np.inf if c < 0 else choice_value(c, outptr, dst, prob, rc, gamma, v)


@njit(nogil=True, cache=True)
def _gpi_table(
    indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray, rc: FloatArray,
    goal: BoolArray, gamma: float, horizon: int, topo: IntArray, sources: IntArray,
    max_rows: int,
) -> tuple[int, IntArray, int]:
    """``(status, table, passes)`` as :func:`app.solvers.exact._optimal`'s, of the GPI
    policy over ``sources`` (each source's choice per state). The sources' values run
    alongside: the tail is stationary once none of them changes."""
    m = sources.shape[0]
    n = len(indptr) - 1
    if n > 0 and len(topo) == n:
        v = np.full((m, n), -np.inf)
        for s in topo:
            for i in range(m):
                v[i, s] = 0.0 if goal[s] else _source_value(s, sources[i, s], outptr, dst, prob,
                                                            rc, gamma, v[i])
        table = np.full((1, n), -1, dtype=np.int64)
        for s in range(n):
            if not goal[s]:
                table[0, s] = _gpi_choice(s, indptr, outptr, dst, prob, rc, gamma, v)
        return 0, table, 1
    prev = np.zeros((m, n))
    cur = np.empty((m, n))
    table = np.full((min(horizon, 64, max_rows), n), -1, dtype=np.int64)
    rows = 0
    for k in range(1, horizon + 1):
        if k > max_rows:
            return 2, table[:0], k - 1
        table = grow_rows(table, k, min(horizon, max_rows))
        changed = False
        for s in range(n):
            if goal[s]:
                table[k - 1, s] = -1
                for i in range(m):
                    cur[i, s] = 0.0
                continue
            table[k - 1, s] = _gpi_choice(s, indptr, outptr, dst, prob, rc, gamma, prev)
            for i in range(m):
                cur[i, s] = _source_value(s, sources[i, s], outptr, dst, prob, rc, gamma,
                                          prev[i])
                changed |= cur[i, s] != prev[i, s]
        prev, cur = cur, prev
        rows = k
        if not changed:
            break
    return 0, table[:rows], rows


def gpi_stochastic(graph: StochasticGraph, objective: Objective,
                   options: SolverOptions | None = None) -> Solution:
    """Generalized policy improvement over the source policies, evaluated on P̂."""
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    h, gamma = int(objective.horizon), float(objective.gamma)
    sources = source_policies(graph)
    dag = one_pass(graph, h)
    topo = graph.topo if dag and graph.topo is not None else np.zeros(0, dtype=np.int64)
    cap = max_rows(graph)
    status, table, passes = _gpi_table(graph.indptr, graph.outptr, graph.dst, graph.prob, rc,
                                       goal, gamma, h, topo, sources, cap)
    if status == 2:
        raise rows_limit(graph, h, cap)
    returns = source_returns(graph, objective, rc, goal, sources)
    # GPI can know a value where no source does from the start (one may from a successor);
    # where it knows none, ``answer`` refuses
    return answer(graph, objective, options, table, rc, goal, solver="gpi",
                  guarantee=STOCHASTIC_GUARANTEE.format(m=graph.n_terms),
                  stats={"method": "gpi", "sources": graph.n_terms,
                         "sources_known": sum(r > -np.inf for r in returns),
                         "iterations": int(passes), "candidates": graph.n_terms}, t0=t0)


_STRICT = ConfigDict(extra="forbid")


@with_config(_STRICT)
class GpiStats(TypedDict):
    method: str
    sources: int
    sources_reaching_goal: int
    sources_used: NotRequired[int]
    candidates: NotRequired[int]
    fallback: NotRequired[str]
    """``transfer`` when no source policy reaches a goal within the horizon."""
    source_term: NotRequired[int]
    source_model: NotRequired[int | None]
    source_task: NotRequired[str | None]
    solve_ms: float


@with_config(_STRICT)
class GpiStochasticStats(PolicyStats):
    sources: int
    sources_known: int
    """The source policies whose value under P̂ is known."""
    iterations: int
    candidates: int


def warm_up() -> None:
    """Compile (or load from numba's cache) the GPI kernel, on a DAG and on a cycle, and the
    answer's (the deterministic GPI is numpy)."""
    indptr, outptr, dst, prob, rc, goal, topos = warm_up_model()
    sources = np.array([[0, -1]], dtype=np.int64)
    for topo in topos:
        _gpi_table(indptr, outptr, dst, prob, rc, goal, 0.9, 3, topo, sources, 100)
    policy_table.warm_up()


SPEC = SolverSpec("gpi", gpi, reads_q=True, needs_env=False, stats=GpiStats, warm_up=warm_up,
                  reproduce=True, stochastic=gpi_stochastic, stochastic_stats=GpiStochasticStats)
