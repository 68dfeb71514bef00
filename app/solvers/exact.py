"""qstore's exact composer: dynamic programming on the composed MDP over the stored graph.

With ``r_c = Σ w_i r_i`` on every stored edge, the best path of at most ``H`` steps from the
start to a goal is a finite-horizon control problem on a known deterministic graph, so it is
solved exactly, not bounded:

- on a DAG whose longest path from the start is at most ``H`` (the horizon cannot bind), one
  backward pass over the topological levels: ``V(s) = max_a r_c(s, a) + γ V(s')``, ``O(|E|)``;
- otherwise (cycles, or a binding horizon), backward induction on ``V_k``, the best return in
  at most ``k`` steps, ``O(H·|E|)``. It stops early only at a fixed point ``V_k = V_{k−1}``,
  after which every further ``V`` is the same, so stopping changes nothing. It holds two
  rows of ``V`` and, to walk the path forward, each state's best edge for every k (a byte
  each where no state has over 256 edges): ``H × |S|`` bytes, not eight times as many.

Goals are absorbing (``V = 0``); a state from which no goal can be reached has ``V = −∞``.
Ties go to the lowest edge index (lowest action). The loops are compiled with numba: the
same code in numpy pays a fixed cost per level or per step that dominates small graphs.

On a stochastic model (:func:`exact_stochastic`): finite-horizon dynamic programming on the
estimated P̂ (the objective is :mod:`app.solvers.policy_table`'s). Backward induction on
``V_k``, the best expected return with ``k`` steps left: ``V_0 = 0``; at a goal ``V_k = 0``;
else ``V_k(s) = max_a Σ_s' P̂(s'|s,a)·(R̂_c(s, a) + γ·V_{k−1}(s'))`` over the state's kept
``(s, a)`` (``R̂_c = Σ_i w_i R̂_i`` composed once per ``(s, a)``, not per outcome). A non-goal
state with no kept ``(s, a)`` (nothing recorded past it) is worth ``−∞`` while steps remain,
and so is every ``(s, a)`` with such a successor: the policies compared are exactly those whose
every step, while steps remain, is one every term recorded, and their values are exact for
(P̂, R̂). The induction stops at the first ``k`` with ``V_k = V_{k−1}`` (every later step's
greedy action is then that of step ``k``); on a DAG whose longest trajectory from the start is
shorter than the horizon, one backward pass in topological order is exact and the policy does
not depend on the steps left. The policy is then answered as every stochastic one is
(:func:`~app.solvers.policy_table.answer`).
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from numba import njit
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.core.graph import AnyInt, FloatArray, Graph, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.solvers import policy_table
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    composed_rewards,
    score_steps,
)
from app.solvers.policy_table import (
    MAX_VALUE_TABLE,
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

BoolArray = NDArray[np.bool_]

GUARANTEE = (
    "optimal over the stored graph: no path of at most {h} steps from the start to a goal, "
    "over the edges every term recorded, has a higher composed return"
)


@njit(nogil=True, cache=True, inline="always")
def _best_edge(
    s: int, indptr: IntArray, dst: AnyInt, rc: FloatArray, gamma: float, v: FloatArray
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


@njit(nogil=True, cache=True, inline="always")
def _choose(
    s: int, indptr: IntArray, dst: AnyInt, rc: FloatArray, gamma: float, v: FloatArray,
    choice: AnyInt,
) -> float:
    """:func:`_best_edge` of ``s``: its value returned, its edge (as an offset among the
    state's) into ``choice[s]``, 0 where no successor reaches a goal (no walk goes there)."""
    e, q = _best_edge(s, indptr, dst, rc, gamma, v)
    choice[s] = e - indptr[s] if e >= 0 else 0
    return q


@njit(nogil=True, cache=True)
def _dag_choices(
    indptr: IntArray, dst: AnyInt, rc: FloatArray, goal: BoolArray, gamma: float,
    choice_like: AnyInt,
) -> tuple[list[AnyInt], FloatArray]:
    """One backward pass: on a DAG, :func:`app.core.graph.build_graph` numbers states so that every
    edge goes to a lower id, so ascending ids is a reverse topological order. Returns the one
    row of best edges (V does not depend on the steps left) and V."""
    n = len(indptr) - 1
    v = np.full(n, -np.inf)
    choice = np.zeros(n, dtype=choice_like.dtype)
    for s in range(n):
        v[s] = 0.0 if goal[s] else _choose(s, indptr, dst, rc, gamma, v, choice)
    return [choice], v


@njit(nogil=True, cache=True)
def _induction_choices(
    indptr: IntArray, dst: AnyInt, rc: FloatArray, goal: BoolArray, gamma: float,
    horizon: int, start: int, choice_like: AnyInt,
) -> tuple[list[AnyInt], FloatArray]:
    """Backward induction on ``V_k``, the best return in at most k steps, for k ≤ horizon,
    stopping at the first fixed point ``V_K = V_{K−1}``. Only two rows of V are held: the
    walk needs each state's best edge with k steps left (row k−1 of the choices returned,
    each a block of its own, one byte an entry where the states' edges allow), and the
    start's ``V_0, V_1, …`` (returned) to choose its budget."""
    n = len(indptr) - 1
    prev, cur = np.empty(n), np.empty(n)
    for s in range(n):
        prev[s] = 0.0 if goal[s] else -np.inf
    at_start = [prev[start]]
    choices = []
    for _ in range(horizon):
        choice = np.zeros(n, dtype=choice_like.dtype)
        changed = False
        for s in range(n):
            v = 0.0 if goal[s] else _choose(s, indptr, dst, rc, gamma, prev, choice)
            cur[s] = v
            changed |= v != prev[s]
        choices.append(choice)
        if not changed:
            break
        at_start.append(cur[start])
        prev, cur = cur, prev
    return choices, np.array(at_start)


@njit(nogil=True, cache=True)
def _walk(
    indptr: IntArray, dst: AnyInt, goal: BoolArray, start: int, choices: list[AnyInt],
    budget: int,
) -> IntArray:
    """Follow the best edges forward, the budget b dropping by one each step: with b steps
    left, row ``b − 1`` of the choices (the last row past a fixed point)."""
    path = np.empty(budget, dtype=np.int64)
    last = len(choices) - 1
    s, n = start, 0
    for t in range(budget):
        if goal[s]:
            break
        e = indptr[s] + choices[min(budget - t - 1, last)][s]
        path[n] = e
        n += 1
        s = dst[e]
    return path[:n]


@njit(nogil=True, cache=True)
def _solve_into(
    indptr: IntArray, dst: AnyInt, reward: FloatArray, w: FloatArray, goal: BoolArray,
    gamma: float, horizon: int, start: int, dag_budget: int, rc: FloatArray,
    choice_like: AnyInt,
) -> tuple[int, IntArray, int]:
    """One weight vector: ``r_c`` into ``rc``, the values, the path. Returns a status (0: a
    path, 1: none, 2: ``r_c`` overflows), the path's edges and the backward passes made.
    ``dag_budget ≥ 0``: one pass on a DAG, the walk bounded by it; ``−1``: backward induction.
    ``r_c`` is summed here, term by term, so a batch and a single solve agree to the bit."""
    m, n_edges = reward.shape
    for e in range(n_edges):
        acc = 0.0
        for i in range(m):
            acc += w[i] * reward[i, e]
        if not np.isfinite(acc):
            return 2, np.empty(0, dtype=np.int64), 0
        rc[e] = acc
    if dag_budget >= 0:
        choices, v = _dag_choices(indptr, dst, rc, goal, gamma, choice_like)
        best, budget, passes = v[start], dag_budget, 1
    else:
        choices, at_start = _induction_choices(indptr, dst, rc, goal, gamma, horizon, start,
                                               choice_like)
        # V_k only grows with k: the least budget already worth the optimum gives a shortest
        # optimal path (with γ = 1, zero-reward cycles would let ties wander otherwise).
        best = at_start[-1]
        budget = 0
        while at_start[budget] != best:
            budget += 1
        passes = len(at_start) - 1
    if not np.isfinite(best):
        return 1, np.empty(0, dtype=np.int64), passes
    return 0, _walk(indptr, dst, goal, start, choices, budget), passes


@njit(nogil=True, cache=True)
def _solve_many(
    indptr: IntArray, dst: AnyInt, reward: FloatArray, weights: FloatArray,
    goal: BoolArray, gamma: float, horizon: int, start: int, dag_budget: int,
    choice_like: AnyInt,
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Every row of ``weights`` in one compiled loop: the paths back to back (``offsets``
    into ``flat``), each one's status and backward passes (as :func:`_solve_into`)."""
    k = weights.shape[0]
    rc = np.empty(reward.shape[1])
    flat = np.empty(max(16, 4 * k), dtype=np.int64)
    offsets = np.zeros(k + 1, dtype=np.int64)
    status = np.zeros(k, dtype=np.int64)
    passes = np.zeros(k, dtype=np.int64)
    for j in range(k):
        st, path, p = _solve_into(indptr, dst, reward, weights[j], goal, gamma, horizon, start,
                                  dag_budget, rc, choice_like)
        status[j], passes[j] = st, p
        end = offsets[j] + len(path)
        if end > len(flat):
            grown = np.empty(max(2 * len(flat), end), dtype=np.int64)
            grown[: offsets[j]] = flat[: offsets[j]]
            flat = grown
        flat[offsets[j]:end] = path
        offsets[j + 1] = end
    return flat[: offsets[k]], offsets, status, passes


CHOICE_DTYPES = (np.uint8, np.int32)


def _choice_like(graph: Graph) -> AnyInt:
    """What the best edges are kept in: a byte a state where no state has over 256 edges."""
    wide = graph.max_out_degree > np.iinfo(np.uint8).max + 1
    return np.empty(0, dtype=CHOICE_DTYPES[wide])


def table_limit(n_states: int, max_depth: int | None, horizon: int) -> SolverLimitError | None:
    """Why backward induction cannot run on a graph of ``n_states`` whose longest path is
    ``max_depth`` (``None``: it has a cycle) within ``horizon``, or ``None`` if it can: one
    pass serves a DAG the horizon does not bind; otherwise the table of best edges a step
    needs ``(horizon + 1) × n_states`` entries. Decided from the shape alone, so a compose
    checks it before the graph is built where the shape is known first."""
    if max_depth is not None and max_depth <= horizon:
        return None
    if (horizon + 1) * n_states > MAX_VALUE_TABLE:
        why = ("on a graph with cycles" if max_depth is None
               else "on a DAG with a path longer than the horizon")
        return SolverLimitError(
            f"horizon {horizon} × {n_states} states exceeds the exact solver's table of "
            f"best edges a step ({MAX_VALUE_TABLE} entries), which it keeps {why}; lower the "
            "horizon",
            limit="horizon",
        )
    return None


def _plan(graph: Graph, objective: Objective) -> tuple[str, int]:
    """``("dag", the walk's budget)`` when one backward pass is exact, else
    ``("backward-induction", −1)`` once its table of best edges is known to fit."""
    h = int(objective.horizon)
    if graph.levels is not None and graph.max_depth is not None and graph.max_depth <= h:
        # the DAG bounds the walk; V does not depend on the steps left. Not ``h``: the walk
        # allocates its path up front, and a horizon of 10^10 is a valid request.
        return "dag", min(h, graph.max_depth)
    refused = table_limit(graph.n_states,
                          graph.max_depth if graph.levels is not None else None, h)
    if refused is not None:
        raise refused
    return "backward-induction", -1


def _weights(graph: Graph, weights: FloatArray) -> FloatArray:
    w = np.ascontiguousarray(weights, dtype=np.float64)
    if w.shape[-1:] != (graph.n_terms,):
        raise ValueError(f"expected {graph.n_terms} weights, got {w.shape}")
    return w


def _no_path(graph: Graph, h: int) -> NoPathError:
    return NoPathError(
        f"no path of at most {h} steps from the start reaches a goal over the "
        f"{graph.n_edges} edges every term recorded"
    )


OVERFLOW = "the weighted rewards overflow a float64: scale the weights down"


def exact(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """The optimal path over the stored graph; raises :class:`NoPathError` if there is none.
    A batch of one: :func:`exact_many` and it answer alike by construction."""
    return exact_many(graph, np.asarray(objective.weights, dtype=np.float64), objective,
                      options)[0]


BATCH_CHUNK = 256
"""Weight vectors solved per compiled call: the deadline is checked between calls."""


def exact_many(
    graph: Graph, weights: FloatArray, objective: Objective, options: SolverOptions | None = None
) -> list[Solution]:
    """The optimal path for every row of ``weights`` (``objective`` gives the goals, horizon
    and γ), the graph read once and the solves run in compiled loops; ``stats["solve_ms"]``
    is the batch's time shared equally."""
    t0 = time.perf_counter()
    w = _weights(graph, np.atleast_2d(weights))
    goal = objective.goal_mask(graph)
    h, gamma = int(objective.horizon), float(objective.gamma)
    method, dag_budget = _plan(graph, objective)
    choice_like = _choice_like(graph)
    flats, offsets_, passes_ = [], [np.zeros(1, dtype=np.int64)], []
    for lo in range(0, len(w), BATCH_CHUNK):
        if options is not None and lo:
            options.check_deadline("exact", f"after {lo} of {len(w)} weight vectors")
        flat, offsets, status, passes = _solve_many(
            graph.indptr, graph.dst, graph.reward, w[lo:lo + BATCH_CHUNK], goal, gamma, h,
            graph.start, dag_budget, choice_like)
        if (status == 2).any():
            j = lo + int(np.argmax(status == 2))
            where = f"weight vector {j}: " if w.shape[0] > 1 else ""
            raise SolverLimitError(f"{where}{OVERFLOW}", limit="overflow")
        if (status == 1).any():
            raise _no_path(graph, h)
        flats.append(flat)
        offsets_.append(offsets[1:] + offsets_[-1][-1])
        passes_.append(passes)
    flat, offsets = np.concatenate(flats), np.concatenate(offsets_)
    passes = np.concatenate(passes_)
    steps, rets, terms = score_steps(flat, offsets, graph.reward, w, gamma)
    # the states after each step, and whether each path ends in a goal
    after = graph.dst[flat]
    ends = np.where(offsets[1:] > offsets[:-1], after[np.maximum(offsets[1:] - 1, 0)],
                    graph.start) if len(flat) else np.full(len(w), graph.start)
    reached = goal[ends].tolist()
    actions = graph.action[flat]
    # every path's states back to back, each from the start: path j's at offsets[j] + j
    states = np.insert(graph.states[after], offsets[:-1], graph.states[graph.start])
    share = (time.perf_counter() - t0) * 1000.0 / max(1, len(w))
    guarantee = GUARANTEE.format(h=h)
    bounds, returns, term_returns = offsets.tolist(), rets.tolist(), terms.tolist()
    iterations = passes.tolist()
    return [
        Solution(
            edges=flat[a:b], states=states[a + j : b + j + 1], actions=actions[a:b],
            step_rewards=steps[a:b], ret=returns[j], term_returns=tuple(term_returns[j]),
            reached_goal=reached[j], solver="exact", guarantee=guarantee,
            stats={"method": method, "iterations": iterations[j], "solve_ms": share},
        )
        for j, (a, b) in enumerate(itertools.pairwise(bounds))
    ]


# --- on a stochastic model ---------------------------------------------------------------

STOCHASTIC_GUARANTEE = (
    "optimal for the estimated model P̂ = n(s, a, s')/n(s, a), pooled over the terms' models, "
    "with each term's reward its mean over the outcomes it recorded per (s, a): "
    "no policy whose every step (while steps remain) is an (s, a) every term recorded has a "
    "higher expected composed return over at most {h} steps from the start; its least-visited "
    "(s, a) was recorded {v}"
)


@njit(nogil=True, cache=True)
def _greedy(s: int, indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray,
            rc: FloatArray, gamma: float, v: FloatArray) -> tuple[int, float]:
    """The best choice at ``s`` and its value; ties to the lowest action."""
    best_c, best_q = -1, -np.inf
    for c in range(indptr[s], indptr[s + 1]):
        q = choice_value(c, outptr, dst, prob, rc, gamma, v)
        if q > best_q:
            best_c, best_q = c, q
    return best_c, best_q


@njit(nogil=True, cache=True)
def _optimal(
    indptr: IntArray, outptr: IntArray, dst: IntArray, prob: FloatArray, rc: FloatArray,
    goal: BoolArray, gamma: float, horizon: int, start: int, topo: IntArray, max_rows: int,
) -> tuple[int, IntArray, float, int]:
    """``(status, table, V_H(start), passes)``: ``table[k − 1, s]`` is the choice with ``k``
    steps left (``k ≥ len(table)``: the last row), ``-1`` where none is finite. ``topo`` of
    every state: the one DAG pass; empty: backward induction. Status 2: more than
    ``max_rows`` rows would be needed."""
    n = len(indptr) - 1
    if n > 0 and len(topo) == n:
        v = np.full(n, -np.inf)
        table = np.full((1, n), -1, dtype=np.int64)
        for s in topo:
            if goal[s]:
                v[s] = 0.0
            else:
                table[0, s], v[s] = _greedy(s, indptr, outptr, dst, prob, rc, gamma, v)
        return 0, table, v[start], 1
    prev = np.zeros(n)  # V_0: the episode is over, worth 0 wherever it is
    cur = np.empty(n)
    table = np.full((min(horizon, 64, max_rows), n), -1, dtype=np.int64)
    rows = 0
    for k in range(1, horizon + 1):
        if k > max_rows:
            return 2, table[:0], -np.inf, k - 1
        table = grow_rows(table, k, min(horizon, max_rows))
        changed = False
        for s in range(n):
            if goal[s]:
                c, v_s = -1, 0.0
            else:
                c, v_s = _greedy(s, indptr, outptr, dst, prob, rc, gamma, prev)
            table[k - 1, s] = c
            cur[s] = v_s
            changed |= v_s != prev[s]
        prev, cur = cur, prev
        rows = k
        if not changed:
            break
    return 0, table[:rows], prev[start] if n else 0.0, rows


def exact_stochastic(graph: StochasticGraph, objective: Objective,
                     options: SolverOptions | None = None) -> Solution:
    """The optimal policy for P̂; raises :class:`NoPathError` if every policy's value is
    unknown (each enters, with steps left, a state nothing was recorded past)."""
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    h, gamma = int(objective.horizon), float(objective.gamma)
    dag = one_pass(graph, h)
    topo = graph.topo if dag and graph.topo is not None else np.zeros(0, dtype=np.int64)
    cap = max_rows(graph)
    status, table, value, passes = _optimal(graph.indptr, graph.outptr, graph.dst, graph.prob,
                                            rc, goal, gamma, h, graph.start, topo, cap)
    if status == 2:
        raise rows_limit(graph, h, cap)
    if value == -np.inf:
        raise NoPathError(
            f"no policy from the start stays, for {h} steps or until a goal, on the "
            f"{graph.n_choices} (s, a) every term recorded: each "
            "enters a state nothing was recorded past while steps remain")
    return answer(graph, objective, options, table, rc, goal, solver="exact",
                  guarantee=STOCHASTIC_GUARANTEE,
                  stats={"method": "dag" if dag else "backward-induction",
                         "iterations": int(passes), "steps_left_rows": len(table)},
                  t0=t0)


def exact_stochastic_many(graph: StochasticGraph, weights: FloatArray, objective: Objective,
                          options: SolverOptions | None = None) -> list[Solution]:
    """:func:`exact_stochastic` for every row of ``weights``."""
    out = []
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    for j, row in enumerate(w):
        if options is not None and j:
            options.check_deadline("exact", f"after {j} of {len(w)} weight vectors")
        out.append(exact_stochastic(
            graph, Objective(tuple(row.tolist()), objective.goals, objective.horizon,
                             objective.gamma), options))
    return out


_STRICT = ConfigDict(extra="forbid")


@with_config(_STRICT)
class ExactStats(TypedDict):
    method: str
    """``dag`` or ``backward-induction``."""
    iterations: int
    """Backward passes over the graph."""
    solve_ms: float


@with_config(_STRICT)
class ExactStochasticStats(PolicyStats):
    iterations: int
    steps_left_rows: int
    """The steps-left rows of its policy table (the last serves every steps left beyond)."""


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels of both dynamics, so no request pays
    for it."""
    indptr = np.array([0, 0, 1], dtype=np.int64)
    dst, reward = np.array([0], dtype=np.int32), np.array([[1.0]])  # a build's dst
    goal = np.array([True, False])
    for budget, like in itertools.product((1, -1), CHOICE_DTYPES):
        choice_like = np.empty(0, dtype=like)
        _solve_into(indptr, dst, reward, np.ones(1), goal, 1.0, 2, 1, budget, np.empty(1),
                    choice_like)
        flat, offsets, _, _ = _solve_many(indptr, dst, reward, np.ones((2, 1)), goal, 1.0, 2, 1,
                                          budget, choice_like)
    score_steps(flat, offsets, reward, np.ones((2, 1)), 1.0)
    # on a stochastic model: one DP pass over a DAG, backward induction over a cycle
    m_indptr, outptr, m_dst, prob, rc, m_goal, topos = warm_up_model()
    for topo in topos:
        _optimal(m_indptr, outptr, m_dst, prob, rc, m_goal, 0.9, 3, 0, topo, 100)
    policy_table.warm_up()


SPEC = SolverSpec("exact", exact, reads_q=False, needs_env=False, stats=ExactStats,
                  warm_up=warm_up, shape_limit=table_limit, reproduce=True, batch=exact_many,
                  stochastic=exact_stochastic, stochastic_stats=ExactStochasticStats)
