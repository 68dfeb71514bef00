"""Sound bounds for ex-nonzero-discount (paper Algorithms 4 and 6): visit counts, rewards, values.

Three layers, each sound given the one below it and the assumptions stated here.

**1. Visit counts η(s, a): MinItr ≤ η ≤ MaxItr** (paper §4.1, Algorithm 6). ``visits > 0`` is the
count itself (the edge recorder counts every Q update of the pair). ``visits == 0`` means
unknown, and then:

- MinItr = 1 where ``q ≠ 0`` (Q starts at 0, so a non-zero Q was updated), else 0: a stored
  edge with ``q = 0`` may never have been visited (a dense Q-table upload stores every
  transition), so the paper's "a recorded edge was visited" is not assumed.
- *Acyclic episodes* (every episode visits a state at most once, so it updates at most one
  action there and enters a state through at most one edge). It holds when the env's full
  model is given (``SolverOptions.env``) and has no cycle from its start, or when the stored
  graph is a DAG and no edge was left out or in conflict (``graph.stats``): a trajectory that
  revisited a state would have recorded a cycle, and the loader keeps every edge a term
  recorded out of a state the graph reaches. With E = the model's episodes:
  MaxItr(s,a) ≤ E − Σ_{a'≠a} MinItr(s,a') and ≤ E − Σ_{(p,b)≠(s,a) into s'} MinItr(p,b).
  The paper's "E − (OutDeg(s) − 1)" and "E − (InDeg(s') − 1)" are these with every MinItr = 1,
  which is only sound for edges known to have been visited.
- *Flow*, with the env's model, when no episode can be truncated (acyclic from the env's start,
  longest path ≤ its horizon) and the model ran all E of its episodes: every arrival at a
  non-goal state with available actions is followed by exactly one update there. So at a
  state with a single available action a, MinItr(s,a) ≥ arrivals ≥ [E if s is the env's
  start] + Σ_{edges into s} MinItr (a forward pass); and if every available action of s' is a
  stored edge,
  MaxItr(s,a) ≤ Σ_{a'} MaxItr(s',a') − Σ_{other edges into s'} MinItr (a backward pass).
  The paper applies these from the stored graph's degrees alone, which is unsound when an
  action was taken but is not in the graph (edges every term did not record are left out),
  and when episodes are cut off by the horizon.

Without either assumption MaxItr = ∞ — which costs little: η enters below only through
``c(η) = 1 − (1−α)^η``, already ≈ 1 for the hundreds of visits of a trained model.

**2. Rewards r_i(s, a).** Stored rewards are exact (``lo = hi = r``). For a term whose rewards
were recovered from q (``graph.stats.recovered[i]``), from the Q-update with Q initialised to 0
(paper Eqs. 1–2; Lemma 2 for γ = 0): after η updates with bootstrap values B_1..B_η,
``Q = Σ_j α(1−α)^{η−j} (r + γ_i B_j) = c(η)·(r + γ_i B̄)``, B̄ a convex combination of the B_j.
So ``r = Q/c(η) − γ_i B̄``, with Q/c(η) monotone in η over [MinItr, MaxItr]. Then:

- γ_i = 0 (any algorithm): ``r = Q/c(η)`` exactly, any sign of reward.
- Q-learning, γ_i > 0, *rewards of one sign* (assumed; a Q-table with both signs refutes it
  and leaves the term unbounded). With rewards ≥ 0 every Q only grows from 0 (by induction:
  each target ``r + γ max Q(s')`` is non-decreasing and Q, a convex combination of past targets
  and 0, stays below it), so each ``B_j = max_a' Q(s',a')`` lies between 0 and its final value;
  rewards ≤ 0 mirror it. The final value is ``(q − r̂)/γ_i`` for the recovered ``r̂`` (the
  recovery bootstraps exactly that max, over all of the term's edges at s'), so
  ``γ_i B̄ ∈ [min(0, D), max(0, D)]`` with ``D = q − r̂``, and ``r`` also has the assumed sign.
- SARSA, γ_i > 0, rewards of one sign: ``B_j = Q(s', a_next) ≥ 0`` (≤ 0) but is not monotone,
  so only ``r ∈ [0, max Q/c]`` (``[min Q/c, 0]``).
- Anything else (DQN, external, no α, γ_i > 0 with a goal that has out-edges: the goals are not
  where training stopped, so the recovery's zero bootstrap there is wrong): unbounded.

The interval is widened to contain the graph's own reward too (a term may mix stored and
recovered rewards and the graph does not say which; a stored one is the truth), and by 1e-9
relative for rounding. The recovery assumes the compose goals are where training ended.

**3. Composed values.** ``Q*_c(s,a) = r_c(s,a) + γ·V*_c(s')`` over the stored graph (goals
absorbing with V = 0, V = −∞ where no goal is reachable), bounded in reverse topological order:
``UB_c(s,a) = Σ_i (w_i > 0 ? w_i·hi_i : w_i·lo_i) + γ·max_a' UB_c(s',a')`` and LB alike (a max
of values in intervals lies between the max of the lower and the max of the upper ends). With
stored rewards LB = UB = Q*_c. When the horizon H binds (a path longer than H exists) the same
recursion is indexed by the steps left, ``Q*_k(s,a) = r_c + γ·V*_{k−1}(s')``, ``V*_0 = 0`` at
goals and −∞ elsewhere, ``k = 1..H``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.graph import AnyInt, FloatArray, Graph, IntArray
from app.core.mdp import TabularMDP

BoolArray = NDArray[np.bool_]

ROUNDING = 1e-9
"""Relative widening of inferred reward intervals, for floating-point error."""

BoundKind = Literal["stored", "inferred", "unbounded"]


# --- 1. visit counts --------------------------------------------------------------------------


@dataclass(frozen=True)
class EnvFacts:
    """What the env's full model says about how a term was trained, on the graph's states."""

    n_avail: IntArray
    """Actions available at each local state in the env."""
    train_goal: BoolArray
    """Local states where training episodes end (the env's goals)."""
    train_start: int
    """Local id of the env's start state (where every episode begins), −1 if not in the graph."""
    acyclic: bool
    """No cycle is reachable from the env's start: no episode revisits a state."""
    no_truncation: bool
    """Acyclic and the longest path from the start fits the env's horizon: no episode is cut
    off before it reaches a goal or a dead end."""


@njit(nogil=True, cache=True)
def _longest_path(next_state: IntArray, start: int, goal: BoolArray) -> int:
    """Most steps of any episode from ``start`` (episodes end at goals), −1 if a cycle is
    reachable. Iterative DFS with three colours."""
    n, n_actions = next_state.shape
    colour = np.zeros(n, dtype=np.int8)  # 0 new, 1 on the stack, 2 done
    height = np.zeros(n, dtype=np.int64)
    stack_s = np.empty(n, dtype=np.int64)
    stack_a = np.empty(n, dtype=np.int64)
    top = 0
    stack_s[0], stack_a[0] = start, 0
    colour[start] = 1
    while top >= 0:
        s, a = stack_s[top], stack_a[top]
        if goal[s] or a == n_actions:  # done: a goal's height stays 0
            colour[s] = 2
            top -= 1
            if top >= 0:
                p = stack_s[top]
                height[p] = max(height[p], 1 + height[s])
            continue
        stack_a[top] = a + 1
        d = next_state[s, a]
        if d < 0:
            continue
        if colour[d] == 1:
            return -1
        if colour[d] == 2:
            height[s] = max(height[s], 1 + height[d])
            continue
        top += 1
        stack_s[top], stack_a[top] = d, 0
        colour[d] = 1
    return int(height[start])


def env_facts(graph: Graph, env: TabularMDP | None) -> EnvFacts | None:
    """The env's facts on the graph's states, or ``None`` if there is no env or it does not
    match the graph (some stored edge is not one of its transitions)."""
    if env is None or graph.n_states == 0:
        return None
    states = graph.states
    if states.max() >= env.n_states or graph.action.max(initial=0) >= env.n_actions:
        return None
    src = graph.src_of(np.arange(graph.n_edges, dtype=np.int64))
    if not np.array_equal(env.next_state[states[src], graph.action], states[graph.dst]):
        return None
    goal_env = np.zeros(env.n_states, dtype=bool)
    goal_env[env.goals] = True
    longest = _longest_path(env.next_state.astype(np.int64), int(env.start), goal_env)
    acyclic = longest >= 0
    return EnvFacts(
        n_avail=(env.next_state[states] >= 0).sum(axis=1).astype(np.int64),
        train_goal=goal_env[states],
        train_start=int(graph.local([env.start])[0]),
        acyclic=acyclic,
        no_truncation=acyclic and longest <= env.horizon,
    )


@dataclass(frozen=True)
class VisitBounds:
    """MinItr and MaxItr of every edge for one term (``hi`` is ∞ where unbounded)."""

    lo: IntArray
    hi: FloatArray
    rules: str
    """Which rules applied, for the response's stats."""


@njit(nogil=True, cache=True)
def _visit_passes(
    indptr: IntArray, dst: AnyInt, lo: IntArray, hi: FloatArray, episodes: int,
    acyclic: bool, flow: bool, n_avail: IntArray, train_goal: BoolArray, train_start: int,
) -> None:
    """Tighten ``lo`` (forward, descending ids) then ``hi`` (backward, ascending ids) in place.
    ``episodes < 0``: unknown. On a DAG every edge goes to a lower local id."""
    n = len(indptr) - 1
    if flow:
        arrivals = np.zeros(n, dtype=np.int64)
        for s in range(n - 1, -1, -1):
            if s == train_start and episodes >= 0:
                arrivals[s] += episodes
            e0, e1 = indptr[s], indptr[s + 1]
            if not train_goal[s] and n_avail[s] == 1 and e1 - e0 == 1:
                lo[e0] = max(lo[e0], arrivals[s])
            for e in range(e0, e1):
                arrivals[dst[e]] += lo[e]
    into = np.zeros(n, dtype=np.int64)  # Σ MinItr of the edges into each state
    for e in range(len(dst)):
        into[dst[e]] += lo[e]
    for s in range(n):
        e0, e1 = indptr[s], indptr[s + 1]
        out = 0
        for e in range(e0, e1):
            out += lo[e]
        for e in range(e0, e1):
            d = dst[e]
            others_in = into[d] - lo[e]
            if acyclic and episodes >= 0:
                hi[e] = min(hi[e], float(episodes - (out - lo[e])), float(episodes - others_in))
            if flow and not train_goal[d] and n_avail[d] >= 1 and n_avail[d] == (
                indptr[d + 1] - indptr[d]
            ):
                total = 0.0
                for e2 in range(indptr[d], indptr[d + 1]):
                    total += hi[e2]
                hi[e] = min(hi[e], total - others_in)
            hi[e] = max(hi[e], float(lo[e]))  # only if an assumption was violated


def visit_bounds(graph: Graph, term: int, facts: EnvFacts | None = None) -> VisitBounds:
    """MinItr / MaxItr of each edge's visit count for one term (see the module docstring)."""
    visits = graph.visits[term].astype(np.int64)
    q = graph.q[term]
    known = visits > 0
    lo = np.where(known, visits, (q != 0).astype(np.int64)).astype(np.int64)
    hi = np.where(known, visits.astype(np.float64), np.inf)
    if known.all():
        return VisitBounds(lo, hi, "stored")
    episodes = graph.meta[term].episodes if term < len(graph.meta) else None
    stats = graph.stats
    rules = ["q≠0 ⇒ ≥1"]
    acyclic = False
    flow = False
    if graph.is_dag:
        if facts is not None:
            acyclic = facts.acyclic
            flow = facts.no_truncation
        else:
            acyclic = stats.left_out == 0 and stats.conflicts == 0
    if acyclic and episodes is not None:
        rules.append("acyclic episodes ≤ E − siblings")
    if flow:
        rules.append("flow")
    if graph.is_dag and (acyclic or flow):
        n = graph.n_states
        _visit_passes(
            graph.indptr, graph.dst, lo, hi, -1 if episodes is None else int(episodes),
            acyclic, flow,
            facts.n_avail if facts is not None else np.zeros(n, dtype=np.int64),
            facts.train_goal if facts is not None else np.zeros(n, dtype=bool),
            facts.train_start if facts is not None else -1,
        )
    return VisitBounds(lo, hi, ", ".join(rules))


# --- 2. rewards -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TermBounds:
    """``lo ≤ r_i ≤ hi`` on every edge for one term."""

    lo: FloatArray
    hi: FloatArray
    kind: BoundKind
    note: str
    """The assumption the bounds rest on, or why there are none."""


def learned_fraction(eta: FloatArray, alpha: float) -> FloatArray:
    """``c(η) = 1 − (1−α)^η``: Q after η updates towards a fixed target is c(η) × target."""
    eta = np.asarray(eta, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = -np.expm1(eta * np.log1p(-alpha)) if alpha < 1.0 else np.ones_like(eta)
    c = np.where(np.isinf(eta), 1.0, c)
    result: FloatArray = np.where(eta <= 0, 0.0, c)
    return result


def _unbounded(n: int, note: str) -> TermBounds:
    return TermBounds(np.full(n, -np.inf), np.full(n, np.inf), "unbounded", note)


def term_reward_bounds(
    graph: Graph, term: int, goal: BoolArray, facts: EnvFacts | None = None
) -> TermBounds:
    """Bounds of one term's reward on every edge (see the module docstring)."""
    reward = graph.reward[term]
    n = graph.n_edges
    if not graph.stats.recovered[term]:
        return TermBounds(reward, reward, "stored", "stored rewards")
    meta = graph.meta[term] if term < len(graph.meta) else None
    algorithm = meta.algorithm if meta is not None else None
    alpha = meta.alpha if meta is not None else None
    gamma = meta.gamma if meta is not None else None
    if algorithm not in ("q-learning", "sarsa") or alpha is None or gamma is None:
        return _unbounded(n, f"rewards recovered from q of a {algorithm or 'unknown'} model "
                             "(no α or not tabular): not bounded")
    if not 0.0 < alpha <= 1.0:
        return _unbounded(n, f"α = {alpha} is not a learning rate in (0, 1]: not bounded")
    q = graph.q[term]
    positive, negative = bool((q > 0).any()), bool((q < 0).any())
    if gamma > 0:
        goal_out = np.diff(graph.indptr)[goal]
        if goal_out.any():
            return _unbounded(n, "a goal has stored out-edges, so training did not end there "
                                 "and the recovered rewards are unreliable: not bounded")
        if positive and negative:
            return _unbounded(n, "its Q-values have both signs, so its rewards do too: "
                                 "not bounded")
    visits = visit_bounds(graph, term, facts)
    c_lo = learned_fraction(visits.lo.astype(np.float64), alpha)
    c_hi = learned_fraction(visits.hi, alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        by_lo, by_hi = q / c_lo, q / c_hi
    maybe_unvisited = c_lo <= 0  # then q = 0 and Q/c can be anything
    a_lo = np.where(maybe_unvisited, -np.inf, np.minimum(by_lo, by_hi))
    a_hi = np.where(maybe_unvisited, np.inf, np.maximum(by_lo, by_hi))
    visit_note = f"visits: {visits.rules}"
    if gamma == 0:
        lo, hi = a_lo, a_hi
        note = (f"{algorithm}, γ = 0: Q = (1−(1−α)^η)·r exactly (paper Lemma 2), α = {alpha}; "
                f"{visit_note}")
    else:
        d = q - reward  # γ_i × the final max_a' Q(s', a') the recovery bootstrapped
        signs = [1] if positive else [-1] if negative else [1, -1]
        lo = np.full(n, np.inf)
        hi = np.full(n, -np.inf)
        for sign in signs:
            if algorithm == "q-learning":
                if sign > 0:
                    s_lo, s_hi = np.maximum(a_lo - np.maximum(d, 0.0), 0.0), a_hi
                else:
                    s_lo, s_hi = a_lo, np.minimum(a_hi - np.minimum(d, 0.0), 0.0)
            elif sign > 0:
                s_lo, s_hi = np.zeros(n), np.maximum(a_hi, 0.0)
            else:
                s_lo, s_hi = np.minimum(a_lo, 0.0), np.zeros(n)
            lo, hi = np.minimum(lo, s_lo), np.maximum(hi, s_hi)
        which = ("≥ 0" if positive else "≤ 0" if negative else "of one sign")
        note = (f"{algorithm} from Q = 0 with rewards {which} (assumed), α = {alpha}, "
                f"γ = {gamma}; {visit_note}")
    # a mixed term's stored rewards are the truth: keep them inside; then the assumed sign
    lo, hi = np.minimum(lo, reward), np.maximum(hi, reward)
    if gamma > 0 and (positive or negative):
        if positive:
            lo = np.maximum(lo, 0.0)
        else:
            hi = np.minimum(hi, 0.0)
    with np.errstate(invalid="ignore"):
        lo = lo - ROUNDING * (1.0 + np.abs(lo))
        hi = hi + ROUNDING * (1.0 + np.abs(hi))
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return TermBounds(lo, hi, "inferred", note)


def composed_bounds(
    weights: tuple[float, ...], terms: list[TermBounds]
) -> tuple[FloatArray, FloatArray]:
    """``lo ≤ Σ w_i r_i ≤ hi`` on every edge from each term's interval."""
    n = len(terms[0].lo)
    lo, hi = np.zeros(n), np.zeros(n)
    for w, t in zip(weights, terms, strict=True):
        if w > 0:
            lo, hi = lo + w * t.lo, hi + w * t.hi
        elif w < 0:
            lo, hi = lo + w * t.hi, hi + w * t.lo
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return lo, hi


# --- 3. composed values -----------------------------------------------------------------------


@njit(nogil=True, cache=True)
def _edge_bounds(
    e: int, d: int, rlo: FloatArray, rhi: FloatArray, gamma: float, vlo: FloatArray,
    vhi: FloatArray,
) -> tuple[float, float]:
    if vhi[d] == -np.inf:  # no goal reachable from d (structural: rhi is never −∞)
        return -np.inf, -np.inf
    if gamma == 0.0:
        return rlo[e], rhi[e]
    return rlo[e] + gamma * vlo[d], rhi[e] + gamma * vhi[d]


@njit(nogil=True, cache=True)
def dag_value_bounds(
    indptr: IntArray, dst: AnyInt, rlo: FloatArray, rhi: FloatArray, goal: BoolArray,
    gamma: float,
) -> tuple[FloatArray, FloatArray]:
    """BackTrackDAG: ``LB ≤ Q*_c ≤ UB`` on every edge, one pass in ascending local id (reverse
    topological order on a DAG). Edges out of goals get bounds too (goals are absorbing: a
    path never takes them)."""
    n = len(indptr) - 1
    qlo = np.full(len(dst), -np.inf)
    qhi = np.full(len(dst), -np.inf)
    vlo = np.full(n, -np.inf)
    vhi = np.full(n, -np.inf)
    for s in range(n):
        best_lo, best_hi = -np.inf, -np.inf
        for e in range(indptr[s], indptr[s + 1]):
            lo, hi = _edge_bounds(e, dst[e], rlo, rhi, gamma, vlo, vhi)
            qlo[e], qhi[e] = lo, hi
            best_lo, best_hi = max(best_lo, lo), max(best_hi, hi)
        if goal[s]:
            vlo[s], vhi[s] = 0.0, 0.0
        else:
            vlo[s], vhi[s] = best_lo, best_hi
    return qlo, qhi


@njit(nogil=True, cache=True)
def layered_value_bounds(
    indptr: IntArray, dst: AnyInt, rlo: FloatArray, rhi: FloatArray, goal: BoolArray,
    gamma: float, horizon: int,
) -> tuple[FloatArray, FloatArray]:
    """Rows ``k − 1`` for ``k = 1..horizon`` steps left: ``LB_k ≤ Q*_k ≤ UB_k``."""
    n = len(indptr) - 1
    qlo = np.full((horizon, len(dst)), -np.inf)
    qhi = np.full((horizon, len(dst)), -np.inf)
    vlo = np.full(n, -np.inf)
    vhi = np.full(n, -np.inf)
    for s in range(n):
        if goal[s]:
            vlo[s], vhi[s] = 0.0, 0.0
    nlo, nhi = vlo.copy(), vhi.copy()
    for k in range(horizon):
        for s in range(n):
            best_lo, best_hi = -np.inf, -np.inf
            for e in range(indptr[s], indptr[s + 1]):
                lo, hi = _edge_bounds(e, dst[e], rlo, rhi, gamma, vlo, vhi)
                qlo[k, e], qhi[k, e] = lo, hi
                best_lo, best_hi = max(best_lo, lo), max(best_hi, hi)
            if not goal[s]:
                nlo[s], nhi[s] = best_lo, best_hi
        vlo, vhi = nlo.copy(), nhi.copy()
    return qlo, qhi
