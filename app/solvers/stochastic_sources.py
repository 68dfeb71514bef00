"""``transfer``, ``gpi`` and ``greedy-k`` on a stochastic model: the source policies, evaluated
exactly on the estimated P̂ (policy evaluation by dynamic programming), not by rollouts.

A source policy ``π_i`` is term i's greedy policy over the graph's choices: at each state the
kept ``(s, a)`` with the highest stored ``Q_i(s, a)``, ties to the lowest action. Values follow
:mod:`app.solvers.stochastic`: an episode ends at a goal or after ``horizon`` steps, and a
policy that enters, with steps left, a state where it has no kept ``(s, a)`` has no known value
(``−∞``).

- ``transfer``: each source policy followed as it is; the best expected return wins.
- ``gpi``: ``π(s, k) = argmax_a max_i Q_k^{π_i}(s, a)`` with ``Q_k^{π_i}(s, a) = R̂_c(s, a) +
  γ·Σ_s' P̂·V_{k−1}^{π_i}(s')``, which by the GPI theorem (finite-horizon form) is worth at
  least every source at every state and steps left.
- ``greedy-k``: the choices among each term's top-k by its own Q at each state, then ``exact``.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.graph import FloatArray, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.solvers.common import NoPathError, Objective, Solution, SolverOptions, composed_rewards
from app.solvers.greedy_k import greedy_choices, top_k_choices
from app.solvers.stochastic import (
    answer,
    choice_value,
    exact_stochastic,
    follow,
    grow_rows,
    max_rows,
    one_pass,
    table_limit,
    warm_up_model,
)

BoolArray = NDArray[np.bool_]

TRANSFER_GUARANTEE = (
    "none: the best of the {m} source policies (each term's greedy policy in its own Q over the "
    "recorded (s, a)) by expected composed return over at most {{h}} steps under the estimated "
    "model P̂ (evaluated exactly); its least-visited (s, a) was recorded {{v}}"
)
GPI_GUARANTEE = (
    "at least as good as every source policy: generalized policy improvement over the {m} "
    "terms' greedy policies, each evaluated exactly on the composed reward under the estimated "
    "model P̂, has an expected return over at most {{h}} steps at least each one's whose value "
    "is known; not optimal in general; its least-visited (s, a) was recorded {{v}}"
)
GREEDY_K_GUARANTEE = (
    "optimal for the estimated model P̂ over the top-{k} actions of each term's Q at every "
    "state (equals exact when k ≥ the number of actions, {n}); horizon {{h}}; its "
    "least-visited (s, a) was recorded {{v}}"
)


def source_policies(graph: StochasticGraph) -> IntArray:
    """``[m, n_states]``: each term's greedy choice at each local state, ``-1`` where the
    state has none."""
    return greedy_choices(graph.indptr, graph.q)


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
    """``(status, table, passes)`` as :func:`app.solvers.stochastic._optimal`'s, of the GPI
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


def _source_returns(graph: StochasticGraph, objective: Objective, rc: FloatArray,
                    goal: BoolArray, sources: IntArray) -> list[float]:
    """Each source policy's expected composed return (``−∞``: unknown)."""
    h, gamma = int(objective.horizon), float(objective.gamma)
    w = np.asarray(objective.weights, dtype=np.float64)
    return [float(follow(graph.indptr, graph.outptr, graph.dst, graph.prob, graph.reward,
                         w, goal, gamma, h, graph.start, sources[i : i + 1], False)[1])
            for i in range(len(sources))]


def _best(returns: list[float]) -> int:
    """The source with the highest known expected return (ties: the lowest term)."""
    return max(range(len(returns)), key=lambda i: (returns[i], -i))


def _source_stats(graph: StochasticGraph, returns: list[float], best: int
                  ) -> dict[str, float | int | str | bool | None]:
    meta = graph.meta[best] if best < len(graph.meta) else None
    return {
        "sources": len(returns),
        "sources_known": sum(r > -np.inf for r in returns),
        "source_term": best,
        "source_model": None if meta is None else meta.model_id,
        "source_task": None if meta is None else meta.task,
    }


def _no_source(solver: str, h: int) -> NoPathError:
    return NoPathError(f"{solver}: every source policy enters, within {h} steps, a state "
                       "where no (s, a) every term recorded leaves, so no value is known")


def transfer_stochastic(graph: StochasticGraph, objective: Objective,
                        options: SolverOptions | None = None) -> Solution:
    """The source policy with the best expected return on P̂; ``stats["source_term"]``."""
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    sources = source_policies(graph)
    returns = _source_returns(graph, objective, rc, goal, sources)
    best = _best(returns)
    if returns[best] == -np.inf:
        raise _no_source("transfer", int(objective.horizon))
    return answer(graph, objective, options, sources[best : best + 1], rc, goal,
                  solver="transfer", guarantee=TRANSFER_GUARANTEE.format(m=graph.n_terms),
                  stats={**_source_stats(graph, returns, best), "method": "policy-evaluation",
                         "candidates": len(returns)}, t0=t0)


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
        raise table_limit(graph, h, cap)
    returns = _source_returns(graph, objective, rc, goal, sources)
    # GPI can know a value where no source does from the start (one may from a successor);
    # where it knows none, ``answer`` refuses
    return answer(graph, objective, options, table, rc, goal, solver="gpi",
                  guarantee=GPI_GUARANTEE.format(m=graph.n_terms),
                  stats={"method": "gpi", "sources": graph.n_terms,
                         "sources_known": sum(r > -np.inf for r in returns),
                         "iterations": int(passes), "candidates": graph.n_terms}, t0=t0)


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
    guarantee = GREEDY_K_GUARANTEE.format(k=k, n=graph.n_actions).format(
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


def warm_up() -> None:
    """Compile (or load from numba's cache) the GPI kernel, on a DAG and on a cycle."""
    indptr, outptr, dst, prob, rc, goal, topos = warm_up_model()
    sources = np.array([[0, -1]], dtype=np.int64)
    for topo in topos:
        _gpi_table(indptr, outptr, dst, prob, rc, goal, 0.9, 3, topo, sources, 100)
