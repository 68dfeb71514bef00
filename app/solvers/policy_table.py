"""A policy on a stochastic model as a table of choices by steps left: what every solver's
answer on the estimated P̂ is made of.

The objective on a stochastic model is the expected ``Σ_t γ^t r_c(s_t, a_t, s_{t+1})`` of an
episode from the start that ends on entering a goal (goals are absorbing) or after ``horizon``
steps, under ``P̂(s' | s, a) = n(s, a, s') / n(s, a)`` with each term's reward its mean
``R̂_i(s, a)`` (:mod:`app.core.graph_stochastic`), whose expected composed reward is ``R̂_c(s, a) =
Σ_i w_i R̂_i(s, a)``: the estimated model ``(P̂, R̂)``. Reaching a goal is not required: under
slip no policy may be sure to; the answer reports the probability that it does.

A solver's policy is a table ``table[k − 1, s]``: the choice (a kept ``(s, a)``) at local state
``s`` with ``k`` steps left, the last row serving every ``k`` beyond (one row: a stationary
policy). This module holds what the solvers share around it: a choice's value under P̂
(:func:`choice_value`, the step of every dynamic program here), the table's growth and size
cap, and :func:`answer`, which follows the table forward from the start exactly (the state
distribution step by step): its per-term expected returns, the probability of reaching a goal,
the ``(s, a)`` it takes (``min_visits``) and the ``(state, steps left)`` it reaches, which are
the policy's rows (:class:`~app.solvers.common.Policy`). One rollout, sampled with the request's
seed, is the answer's path; its step rewards are the model's expected ones, ``R̂_i(s, a)``
(there is no reward per outcome to report). The loops are compiled with numba and release the
GIL.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.core.graph import FloatArray, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.solvers.common import (
    NoPathError,
    Objective,
    Policy,
    Solution,
    SolverLimitError,
    SolverOptions,
    score_steps,
)

BoolArray = NDArray[np.bool_]

MAX_VALUE_TABLE = 50_000_000
"""Backward induction keeps, for every k ≤ H, each state's best edge (deterministic) or choice
(stochastic) with k steps left, to walk the path or follow the policy forward: cap ``H × |S|``
entries."""

MAX_POLICY_ROWS = 1_000_000
"""The most rows a policy answer may have."""


def times(n: int | None) -> str:
    """``n`` recorded visits as the guarantee says them: "no times", "1 time", "5 times"."""
    return "no times" if n is None else f"{n} time" + ("" if n == 1 else "s")


@njit(nogil=True, cache=True)
def choice_value(c: int, outptr: IntArray, dst: IntArray, prob: FloatArray, rc: FloatArray,
                 gamma: float, v: FloatArray) -> float:
    """``Σ_s' P̂(s'|c)·(R̂_c(c) + γ·V(s'))``, ``R̂_c`` read once per choice; ``−∞`` if a
    successor is (``−∞`` never multiplied: with γ = 0 it would be NaN). The sum keeps this
    form rather than ``R̂_c + γ·Σ P̂·V``, which is the same value but not the same float: a
    tie between two actions (their R̂_c equal) then breaks as plain value iteration on the
    model breaks it, so the policy is the one the rounding of ``Σ_s' P̂(s'|s, a) r(s, a,
    s')`` picks, as before rewards were kept per choice."""
    r = rc[c]
    acc = 0.0
    for o in range(outptr[c], outptr[c + 1]):
        vd = v[dst[o]]
        if vd == -np.inf:
            return -np.inf
        acc += prob[o] * (r + gamma * vd)
    return acc


@njit(nogil=True, cache=True)
def grow_rows(table: IntArray, need: int, cap: int) -> IntArray:
    """``table`` with room for ``need`` rows (doubling, at most ``cap``), new rows ``-1``."""
    if need <= table.shape[0]:
        return table
    out = np.full((min(max(2 * table.shape[0], need), cap), table.shape[1]), -1, dtype=np.int64)
    out[: table.shape[0]] = table
    return out


@njit(nogil=True, cache=True)
def follow(
    indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray, mean: FloatArray,
    weights: FloatArray, goal: BoolArray, gamma: float, horizon: int, start: int,
    table: IntArray, record: bool,
) -> tuple[int, float, FloatArray, float, BoolArray, IntArray, BoolArray]:
    """Follow ``table`` from the start under P̂, the state distribution step by step:
    ``(status, composed expected return, per-term expected returns, goal probability, choices
    used, first, differs)``; ``mean[i, c]`` is term i's expected reward of choice ``c``.
    Status 1: the policy reaches, with steps left, a non-goal state where it has no action
    (its value is unknown). With ``record`` (else both are empty), what the policy's rows
    need: ``first[s]``, the choice at ``s`` (not a goal) when first reached, which is with
    the most steps left it is reached with (``-1``: never), and ``differs[r, s]`` where ``s``
    is reached later at row ``r`` with another choice (rows are ``min(k, T) − 1`` for ``k``
    steps left). The states are scanned in order each step (the
    support is a mask, not a queue), so the distribution's writes land in one small array;
    the record's arrays are allocated once, outside the loop (growing one inside it would
    slow every step)."""
    n = len(indptr) - 1
    m = mean.shape[0]
    rows = table.shape[0]
    used = np.zeros(len(outptr) - 1, dtype=np.bool_)
    first = np.full(n if record else 0, -1, dtype=np.int64)
    differs = np.zeros((max(rows, 1), n) if record else (0, 0), dtype=np.bool_)
    d = np.zeros(n)
    nd = np.zeros(n)
    cur = np.zeros(n, dtype=np.bool_)
    nxt = np.zeros(n, dtype=np.bool_)
    rets = np.zeros(m)
    goal_p = 0.0
    d[start] = 1.0
    cur[start] = True
    disc = 1.0
    for t in range(horizon):
        row = min(horizon - t, rows) - 1
        moved = False
        for s in range(n):
            if not cur[s]:
                continue
            cur[s] = False
            p = d[s]
            d[s] = 0.0
            if goal[s]:
                goal_p += p
                continue
            c = table[row, s]
            if c < 0:
                return 1, -np.inf, rets, 0.0, used, first, differs
            used[c] = True
            if record:
                if first[s] < 0:
                    first[s] = c
                elif first[s] != c:
                    differs[row, s] = True
            for i in range(m):
                rets[i] += disc * p * mean[i, c]
            for o in range(outptr[c], outptr[c + 1]):
                x = dst[o]
                nd[x] += p * prob[o]
                nxt[x] = True
            moved = True
        d, nd = nd, d
        cur, nxt = nxt, cur
        disc *= gamma
        if not moved:
            break
    for s in range(n):
        if cur[s] and goal[s]:
            goal_p += d[s]
    ret_c = 0.0
    for i in range(m):
        ret_c += weights[i] * rets[i]
    return 0, ret_c, rets, goal_p, used, first, differs


@njit(nogil=True, cache=True)
def _rows(table: IntArray, first: IntArray, differs: BoolArray
          ) -> tuple[IntArray, IntArray, IntArray]:
    """The policy's rows ``(local state, steps left (-1: any), choice)`` from
    :func:`follow`'s record, by state, then steps left ascending: a state's first choice as
    its ``-1`` row, then one for each row where the choice differs. Two passes over ``differs`` in
    memory order (a count per state, then the fill)."""
    rows, n = differs.shape
    at = np.zeros(n + 1, dtype=np.int64)
    for s in range(n):
        at[s + 1] = 1 if first[s] >= 0 else 0
    for r in range(rows):
        for s in range(n):
            if differs[r, s]:
                at[s + 1] += 1
    for s in range(n):
        at[s + 1] += at[s]
    total = at[n]
    local = np.empty(total, dtype=np.int64)
    steps = np.empty(total, dtype=np.int64)
    choice = np.empty(total, dtype=np.int64)
    for s in range(n):
        if first[s] >= 0:
            local[at[s]], steps[at[s]], choice[at[s]] = s, -1, first[s]
            at[s] += 1
    for r in range(rows):  # steps left r + 1, ascending
        for s in range(n):
            if differs[r, s]:
                local[at[s]], steps[at[s]], choice[at[s]] = s, r + 1, table[r, s]
                at[s] += 1
    return local, steps, choice


@njit(nogil=True, cache=True)
def rollout(indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray,
            goal: BoolArray, start: int, horizon: int, table: IntArray, seed: int) -> IntArray:
    """One episode of ``table`` sampled under P̂ (numba's generator, seeded here: the same
    seed gives the same rollout in any thread): its outcome indices."""
    np.random.seed(seed)
    rows = table.shape[0]
    path = np.empty(min(horizon, 1024), dtype=np.int64)
    n = 0
    s = start
    for t in range(horizon):
        if goal[s] or rows == 0:
            break
        c = table[min(horizon - t, rows) - 1, s]
        if c < 0:
            break
        u = np.random.random()
        o = outptr[c + 1] - 1  # the last outcome takes what rounding leaves of the total
        acc = 0.0
        for x in range(outptr[c], outptr[c + 1] - 1):
            acc += prob[x]
            if u < acc:
                o = x
                break
        if n == len(path):
            grown = np.empty(min(2 * n, horizon), dtype=np.int64)
            grown[:n] = path
            path = grown
        path[n] = o
        n += 1
        s = dst[o]
    return path[:n]


def one_pass(graph: StochasticGraph, horizon: int) -> bool:
    """One backward pass is exact: a DAG whose longest trajectory from the start is shorter
    than the horizon (every state is then reached with more steps left than it can use)."""
    return graph.topo is not None and graph.max_depth is not None and graph.max_depth < horizon


def max_rows(graph: StochasticGraph) -> int:
    """The most steps-left rows a policy table of the graph may have."""
    return max(1, MAX_VALUE_TABLE // max(1, graph.n_states))


def rows_limit(graph: StochasticGraph, horizon: int, rows: int) -> SolverLimitError:
    """Why a policy table cannot grow past ``rows`` rows (a 422's ``limit: horizon``)."""
    return SolverLimitError(
        f"the policy table needs more than {rows} rows of steps left × {graph.n_states} states "
        f"(over {MAX_VALUE_TABLE} entries) before its values stop changing, within horizon "
        f"{horizon}; lower the horizon", limit="horizon")


def policy_rows(graph: StochasticGraph, table: IntArray, first: IntArray, differs: BoolArray
                ) -> tuple[IntArray, IntArray, IntArray]:
    """``(env states, steps left (-1: any), actions)`` of the reached ``(state, steps left)``:
    one row a state for the action at the most steps left it is reached with, plus one for
    each steps left it is reached with where the action differs. Env ids ascend with local
    ids, so the rows come sorted by state, then steps left."""
    local, steps, choice = _rows(table, first, differs)
    if len(local) > MAX_POLICY_ROWS:
        raise SolverLimitError(
            f"the policy has {len(local)} rows (state, steps left), more than "
            f"{MAX_POLICY_ROWS}; lower the horizon", limit="policy_rows")
    return graph.states[local], steps, graph.action[choice]


def answer(
    graph: StochasticGraph, objective: Objective, options: SolverOptions | None,
    table: IntArray, rc: FloatArray, goal: BoolArray, *, solver: str, guarantee: str,
    stats: dict[str, float | int | str | bool | None], t0: float,
) -> Solution:
    """The policy ``table`` as an answer: its exact expectations under P̂, its rows and one
    sampled rollout. Raises :class:`NoPathError` when the policy's value is unknown."""
    h, gamma = int(objective.horizon), float(objective.gamma)
    w = np.asarray(objective.weights, dtype=np.float64)
    status, ret_c, rets, goal_p, used, first, differs = follow(
        graph.indptr, graph.outptr, graph.dst, graph.prob, graph.reward, w, goal,
        gamma, h, graph.start, table, True)
    if status:
        raise NoPathError(f"{solver}: its policy enters, with steps left, a state where no "
                          "(s, a) every term recorded leaves: its value is unknown")
    states, steps_left, actions = policy_rows(graph, table, first, differs)
    min_visits = int(graph.visits[used].min()) if used.any() else None
    seed = (options.seed if options is not None else 0) % 2**32
    path = rollout(graph.indptr, graph.outptr, graph.dst, graph.prob, goal, graph.start, h,
                   table, seed)
    # each step's rewards are its (s, a)'s expected ones, R̂_i: the model keeps no other
    choices = graph.choice_of(path)
    step_rewards, ret, per_term = score_steps(choices, np.array([0, len(path)], dtype=np.int64),
                                              graph.reward, w.reshape(1, graph.n_terms), gamma)
    visited = np.concatenate([[graph.start], graph.dst[path]]).astype(np.int64)
    policy = Policy(states=states, steps_left=steps_left, actions=actions,
                    expected_return=float(ret_c), expected_returns=tuple(rets.tolist()),
                    min_visits=min_visits, goal_probability=float(goal_p))
    return Solution(
        edges=path, states=graph.states[visited],
        actions=graph.action[choices], step_rewards=step_rewards,
        ret=float(ret[0]), term_returns=tuple(per_term[0].tolist()),
        reached_goal=bool(goal[visited[-1]]), solver=solver,
        guarantee=guarantee.format(h=h, v=times(min_visits)),
        stats={**stats, "goal_probability": float(goal_p), "policy_rows": len(states),
               "solve_ms": (time.perf_counter() - t0) * 1000.0},
        policy=policy,
    )


@with_config(ConfigDict(extra="forbid"))
class PolicyStats(TypedDict):
    """What every answer on a stochastic model reports (:func:`answer`); each solver's
    stochastic stats add their own fields to these."""

    method: str
    goal_probability: float
    """The policy's probability under P̂ of entering a goal within the horizon."""
    policy_rows: int
    solve_ms: float


def warm_up_model() -> tuple[IntArray, IntArray, IntArray, FloatArray, FloatArray, BoolArray,
                             tuple[IntArray, IntArray]]:
    """What the stochastic kernels' warm-ups compile on: ``indptr, outptr, dst, prob, rc,
    goal`` of a two-state model (state 0's one choice, R̂_c = 1.5, leads back to 0 or on to the
    goal 1), and two ``topo`` orders for it, none (a cycle's path) and one (a DAG's)."""
    return (np.array([0, 1, 1], dtype=np.int64), np.array([0, 2], dtype=np.int64),
            np.array([0, 1], dtype=np.int64), np.array([0.5, 0.5]), np.array([1.5]),
            np.array([False, True]),
            (np.zeros(0, dtype=np.int64), np.array([1, 0], dtype=np.int64)))


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels every answer runs: a table followed
    (with and without its record), its rows, a rollout and the rollout's score."""
    indptr, outptr, dst, prob, _, goal, _ = warm_up_model()
    table = np.array([[0, -1]], dtype=np.int64)
    for record in (True, False):
        follow(indptr, outptr, dst, prob, np.array([[1.5]]), np.ones(1), goal, 0.9, 3, 0, table,
               record)
    _rows(table, np.zeros(2, dtype=np.int64), np.ones(table.shape, dtype=np.bool_))
    rollout(indptr, outptr, dst, prob, goal, 0, 3, table, 0)
    # scored by choice (the model's one), as answer() scores a rollout's outcomes
    score_steps(np.zeros(2, dtype=np.int64), np.array([0, 2], dtype=np.int64),
                np.array([[1.5]]), np.ones((1, 1)), 0.9)
