"""Greedy-k (paper §4.2): keep, at every state, the top-k actions of each term's own Q there,
and return the best start-to-goal path over what is kept.

At each local state ``s`` and for each term ``i``, the ``k`` out-edges of ``s`` with the highest
stored ``Q_i(s, a)`` are kept (ties to the lowest action, so the kept sets are nested in k);
the union over terms is the restricted graph. The paper then enumerates every start-to-goal
path over it and scores each by the composed return; the best of those paths is exactly the
optimum of the composed MDP restricted to the kept edges, so qstore runs the exact dynamic
program (:func:`app.solvers.exact.exact`) on the restricted graph instead: the same answer in
``O(|E|)`` on a DAG (``O(H·|E|)`` with cycles) rather than the paper's ``O(k^|S|)``.

Consequences: with ``k ≥ n_actions`` every edge is kept and Greedy-k *is* exact (on any graph,
DAG or not); the return never decreases as k grows; with small k the restricted graph can lose
the optimal path (k = 1 keeps at most m edges per state) or every path to a goal, in which case
it raises :class:`~app.solvers.common.NoPathError`.

The paper's public code reads the Q-values *at the start state* only, so the actions it keeps
at every state it expands are the start state's top-k — a bug: a term's preferred actions
differ from state to state. Here each state's top-k is read from that state's own Q-values.

On a stochastic model (:func:`greedy_k_stochastic`) the same restriction keeps, at each state,
the choices among each term's top-k by its own Q, and :func:`~app.solvers.exact.exact_stochastic`
answers the best policy over them.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.core.graph import FloatArray, Graph, IntArray, _longest_from
from app.core.graph_stochastic import StochasticGraph
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverOptions,
    composed_rewards,
    score_path,
)
from app.solvers.exact import ExactStochasticStats, exact, exact_stochastic
from app.solvers.exact import warm_up as warm_up_exact
from app.solvers.spec import SolverSpec

BoolArray = NDArray[np.bool_]

GUARANTEE = (
    "best path over the top-{k} actions of each term's Q at every state (no path of at most "
    "{h} steps over those edges has a higher composed return); equals exact when k ≥ the "
    "number of actions ({n}), otherwise it may miss the optimum"
)


def top_k_mask(graph: Graph, k: int) -> BoolArray:
    """Per edge: is it among the top-k out-edges of its source by some term's Q?
    Ties go to the lowest action (edges are stored by action within a state)."""
    return top_k_choices(graph.indptr, graph.q, k)


def top_k_choices(indptr: IntArray, q: FloatArray, k: int) -> BoolArray:
    """Per action of a CSR by state (``q`` is ``[m, actions]``): is it among its state's top-k
    by some term's Q? Ties go to the lowest index (actions are stored by action)."""
    n_edges = q.shape[1]
    keep = np.zeros(n_edges, dtype=bool)
    if n_edges == 0:
        return keep
    edge = np.arange(n_edges, dtype=np.int64)
    src = np.searchsorted(indptr, edge, side="right") - 1
    for i in range(q.shape[0]):
        # sorted by state, then by Q descending, then by action: the first k of each state
        order = np.lexsort((edge, -q[i], src))
        rank = edge - indptr[src[order]]
        keep[order[rank < k]] = True
    return keep


def greedy_choices(indptr: IntArray, q: FloatArray) -> IntArray:
    """``[m, n_states]``: each term's greedy choice at each state of a CSR by state (``q`` is
    ``[m, choices]``), the highest Q of that term, ties to the lowest index; ``-1`` where the
    state has none."""
    n, c = len(indptr) - 1, q.shape[1]
    policies = np.full((q.shape[0], n), -1, dtype=np.int64)
    if c == 0:
        return policies
    choice = np.arange(c, dtype=np.int64)
    src = np.searchsorted(indptr, choice, side="right") - 1
    has = indptr[1:] > indptr[:-1]
    for i in range(q.shape[0]):
        order = np.lexsort((choice, -q[i], src))
        # sorted by state first, so each state's best choice sits where its CSR slice starts
        policies[i, has] = order[indptr[:-1][has]]
    return policies


def restrict(graph: Graph, keep: BoolArray) -> Graph:
    """The same states (same local ids, same levels) with only the kept edges.

    Removing edges keeps every edge going to a lower level, so a DAG's levels stay valid as
    long as no state of level ≥ 1 loses all its out-edges (true of :func:`top_k_mask`, which
    keeps at least one edge wherever there is one); ``max_depth`` is recomputed.
    """
    src = graph.src_of(np.flatnonzero(keep))
    indptr = np.searchsorted(src, np.arange(graph.n_states + 1)).astype(np.int64)
    dst = graph.dst[keep]
    max_depth = graph.max_depth
    if graph.levels is not None:
        max_depth = _longest_from(indptr, dst, graph.levels, graph.start)
    # ``compress`` keeps the [m, E] columns C-ordered (a mask index on axis 1 gives Fortran
    # order): the layout the solvers' kernels are compiled for at start-up
    return replace(
        graph,
        indptr=indptr,
        action=graph.action[keep],
        dst=dst,
        reward=np.compress(keep, graph.reward, axis=1),
        q=np.compress(keep, graph.q, axis=1),
        visits=np.compress(keep, graph.visits, axis=1),
        max_depth=max_depth,
    )


def _count_paths(graph: Graph, goal: BoolArray) -> float:
    """Start-to-goal paths over a DAG's edges (the paths the paper's Greedy-k would score),
    as a float: exact below 2^53, an estimate above."""
    assert graph.levels is not None
    count = np.where(goal, 1.0, 0.0)
    levels, indptr = graph.levels, graph.indptr
    for lv in range(1, len(levels) - 1):
        s0, s1 = int(levels[lv]), int(levels[lv + 1])
        e0, e1 = int(indptr[s0]), int(indptr[s1])
        if e1 > e0:
            # every state of level ≥ 1 has an out-edge, so no reduceat segment is empty
            sums = np.add.reduceat(count[graph.dst[e0:e1]], indptr[s0:s1] - e0)
            count[s0:s1] = np.where(goal[s0:s1], 1.0, sums)
    return float(count[graph.start])


def greedy_k(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """The best path over each state's per-term top-k actions; ``k = options.k`` (default 1)."""
    t0 = time.perf_counter()
    k = 1 if options is None or options.k is None else int(options.k)
    if k < 1:
        raise ValueError(f"greedy-k needs k ≥ 1, got {k}")
    composed_rewards(graph, objective)  # refuses overflowing weights before any work
    keep = top_k_mask(graph, k)
    sub = restrict(graph, keep)
    goal = objective.goal_mask(graph)
    try:
        inner = exact(sub, objective)
    except NoPathError as exc:
        raise NoPathError(
            f"no path of at most {objective.horizon} steps from the start reaches a goal over "
            f"the {sub.n_edges} of {graph.n_edges} edges greedy-k keeps with k = {k}"
            + ("" if k >= graph.n_actions else "; a larger k keeps more")
        ) from exc
    edges = np.flatnonzero(keep)[inner.edges]
    candidates: float | None = None
    if sub.levels is not None and sub.max_depth is not None and sub.max_depth <= objective.horizon:
        candidates = _count_paths(sub, goal)
    return score_path(
        graph,
        edges.astype(np.int64),
        objective,
        solver="greedy-k",
        guarantee=GUARANTEE.format(k=k, h=objective.horizon, n=graph.n_actions),
        goal=goal,
        stats={
            "k": k,
            "edges_kept": int(sub.n_edges),
            "edges_total": int(graph.n_edges),
            "kept_pct": 100.0 * sub.n_edges / graph.n_edges if graph.n_edges else 100.0,
            "candidates": int(candidates) if candidates is not None and candidates < 2**53
            else candidates,
            "method": inner.stats.get("method"),
            "iterations": inner.stats.get("iterations"),
            "solve_ms": (time.perf_counter() - t0) * 1000.0,
        },
    )


# --- on a stochastic model ---------------------------------------------------------------

STOCHASTIC_GUARANTEE = (
    "optimal for the estimated model P̂ over the top-{k} actions of each term's Q at every "
    "state (equals exact when k ≥ the number of actions, {n}); horizon {{h}}; its "
    "least-visited (s, a) was recorded {{v}}"
)


def greedy_k_stochastic(graph: StochasticGraph, objective: Objective,
                        options: SolverOptions | None = None) -> Solution:
    """``exact`` over the choices among each term's top-k by its own Q at every state."""
    t0 = time.perf_counter()
    k = 1 if options is None or options.k is None else int(options.k)
    if k < 1:
        raise ValueError(f"greedy-k needs k ≥ 1, got {k}")
    composed_rewards(graph, objective)
    keep = top_k_choices(graph.indptr, graph.q, k)
    sub = graph.restrict(keep)
    try:
        inner = exact_stochastic(sub, objective, options)
    except NoPathError as exc:
        raise NoPathError(f"greedy-k with k = {k}: {exc}"
                          + ("" if k >= graph.n_actions else "; a larger k keeps more")) from exc
    kept_out = np.flatnonzero(np.repeat(keep, np.diff(graph.outptr)))
    guarantee = STOCHASTIC_GUARANTEE.format(k=k, n=graph.n_actions).format(
        h=int(objective.horizon),
        v="no" if inner.policy is None or inner.policy.min_visits is None
        else inner.policy.min_visits)
    return Solution(
        edges=kept_out[inner.edges], states=inner.states, actions=inner.actions,
        step_rewards=inner.step_rewards, ret=inner.ret, term_returns=inner.term_returns,
        reached_goal=inner.reached_goal, solver="greedy-k", guarantee=guarantee,
        stats={**inner.stats, "k": k, "edges_kept": int(sub.n_choices),
               "edges_total": int(graph.n_choices),
               "kept_pct": 100.0 * sub.n_choices / graph.n_choices if graph.n_choices
               else 100.0, "solve_ms": (time.perf_counter() - t0) * 1000.0},
        policy=inner.policy,
    )


@with_config(ConfigDict(extra="forbid"))
class GreedyKStats(TypedDict):
    k: int
    edges_kept: int
    edges_total: int
    kept_pct: float
    candidates: int | float | None
    method: str | None
    iterations: int | None
    solve_ms: float


@with_config(ConfigDict(extra="forbid"))
class GreedyKStochasticStats(ExactStochasticStats):
    """``exact``'s on the kept choices, and what was kept."""

    k: int
    edges_kept: int
    """The (s, a) kept."""
    edges_total: int
    kept_pct: float


# it runs exact's kernels, on either dynamics
SPEC = SolverSpec("greedy-k", greedy_k, reads_q=True, needs_env=False, stats=GreedyKStats,
                  warm_up=warm_up_exact, reproduce=True, stochastic=greedy_k_stochastic,
                  stochastic_stats=GreedyKStochasticStats)


__all__ = ["SPEC", "GreedyKStats", "greedy_k", "greedy_k_stochastic", "restrict", "top_k_mask"]
