"""``kind: "pareto"`` on a stochastic model: the Pareto front of the deterministic stationary
policies' expected return vectors, by enumerating them where they are few.

On a deterministic graph the front is a dynamic program over sets of path returns
(:mod:`app.solvers.fronts.pareto`); under P̂ it is not: a policy picks one action per state for
every branch at once, so a state's vectors are not the non-dominated sums of its successors'
(that would mix policies). What is exact is to evaluate every deterministic stationary policy
— an action per state, whatever the steps left — on P̂ (the forward pass of
:mod:`app.solvers.policy_table`, exact expectations) and keep the non-dominated vectors. Their
number is the product of each state's choices, so past ``max_policies`` the front is refused
(``limit: "stochastic_policies"``) rather than approximated.

It is the front of those policies, not of every policy: where a state is reached with different
numbers of steps left, a policy that acts there by the steps left mixes two stationary choices
in one episode, and its vector can lie outside this front, even dominate a point of it
(``tests/solvers/fronts/test_stochastic_pareto.py``). Enumerating those is the product over
``(state, steps left)``, past any cap; the guarantee says which front this is. ``convex`` (OLS
with the stochastic ``exact``, which optimises over every policy) is exact for linear
preferences over all of them.
"""

from __future__ import annotations

import math
import time

import numpy as np

from app.core.graph import IntArray
from app.core.graph_stochastic import StochasticGraph
from app.solvers.common import NoPathError, Objective, SolverLimitError, SolverOptions
from app.solvers.fronts.pareto import REL_TOL, Front, FrontPoint
from app.solvers.policy_table import answer, follow

MAX_POLICIES = 4096
"""The most deterministic stationary policies a stochastic Pareto front enumerates."""

GUARANTEE = (
    "exact for the estimated model P̂ over the deterministic stationary policies (an action "
    "per state, for every number of steps left): every Pareto-optimal vector of per-term "
    "expected returns over at most {h} steps from the start, of the policies whose every step "
    "while steps remain is an (s, a) every term recorded, each with its policy and one "
    "rollout (vectors equal within a relative 1e-9 are one). It is not the front over every "
    "policy: a policy whose action at a state depends on the steps left (where the state is "
    "reached with different numbers of them) is not enumerated, and its vector may lie "
    "outside this front, even dominate a point of it; kind 'convex' is exact over every "
    "policy for linear preferences"
)


def _non_dominated(values: np.ndarray) -> list[int]:
    """Indices of the rows no other row weakly dominates (the first of equal rows kept)."""
    tol = REL_TOL * np.maximum(1.0, np.abs(values))
    kept: list[int] = []
    for i in range(len(values)):
        v = values[i]
        dominated = False
        for j in range(len(values)):
            if j == i:
                continue
            w = values[j]
            at_least = bool(np.all(w >= v - tol[i]))
            equal = bool(np.all(np.abs(w - v) <= tol[i]))
            if at_least and (not equal or j < i):
                dominated = True
                break
        if not dominated:
            kept.append(i)
    return kept


def stochastic_pareto_front(graph: StochasticGraph, objective: Objective,
                            options: SolverOptions | None, *, max_points: int,
                            max_policies: int = MAX_POLICIES) -> Front:
    """The Pareto front over the deterministic stationary policies (module docstring)."""
    t0 = time.perf_counter()
    goal = objective.goal_mask(graph)
    choices = np.diff(graph.indptr)
    free = np.flatnonzero((choices > 0) & ~goal)
    count = math.prod(int(c) for c in choices[free])
    if count > max_policies:
        raise SolverLimitError(
            f"kind 'pareto' on a stochastic model enumerates its deterministic stationary "
            f"policies, and this graph has {count} of them (the product of each state's "
            f"recorded actions), more than {max_policies}: kind 'convex' (OLS over the exact "
            "expected returns) is not limited so", limit="stochastic_policies")
    h, gamma, m = int(objective.horizon), float(objective.gamma), graph.n_terms
    zero = np.zeros(m)
    tables: list[IntArray] = []
    values: list[np.ndarray] = []
    digits = np.zeros(len(free), dtype=np.int64)
    for k in range(count):
        if options is not None and k and k % 64 == 0:
            options.check_deadline("pareto", f"after {k} of {count} policies")
        table = np.full((1, graph.n_states), -1, dtype=np.int64)
        table[0, free] = graph.indptr[free] + digits
        status, _, rets, *_ = follow(graph.indptr, graph.outptr, graph.dst, graph.prob,
                                     graph.reward, zero, goal, gamma, h, graph.start, table,
                                     False)
        if not status:
            tables.append(table)
            values.append(rets)
        for d in range(len(free)):  # the next policy: a mixed-radix counter
            digits[d] += 1
            if digits[d] < choices[free[d]]:
                break
            digits[d] = 0
    if not values:
        raise NoPathError("no deterministic stationary policy from the start stays, while "
                          "steps remain, on the (s, a) every term recorded")
    kept = _non_dominated(np.array(values))
    if len(kept) > max_points:
        raise SolverLimitError(f"the Pareto front has {len(kept)} points, more than "
                               f"max_points = {max_points}", limit="max_points")
    points = []
    for i in kept:
        sol = answer(graph, objective, options, tables[i],
                     graph.composed_reward(objective.weights), goal,
                     solver="pareto", guarantee="", stats={}, t0=t0)
        points.append(FrontPoint(returns=tuple(values[i].tolist()), edges=sol.edges,
                                 policy=sol.policy))
    return Front(points=tuple(points), kind="pareto", guarantee=GUARANTEE.format(h=h),
                 stats={"method": "policy-enumeration", "policies": count,
                        "known": len(values), "solve_ms": (time.perf_counter() - t0) * 1000.0})
