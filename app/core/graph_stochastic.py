"""The graph a compose runs on when the env is stochastic: the estimated model P̂ over the
``(s, a)`` every term recorded.

A stochastic model's edges are ``(src, action, dst)`` with their own count n(s, a, s') and each
term's reward r_i(s, a, s'). The build keeps:

- the ``(s, a)`` every term recorded, whatever successors each saw. The transition counts are
  the env's, shared by every task, so they are pooled across the terms' models (each model
  once, however many of its components the terms compose) over the union of their
  successors: ``P̂(s' | s, a) = n(s, a, s') / n(s, a)``. Each term's reward is its own
  empirical mean over the outcomes it observed, ``R̂_i(s, a) = Σ_s' n_i(s, a, s') r_i(s, a,
  s') / n_i(s, a)``, one value per ``(s, a)``: the estimated model is ``(P̂, R̂)``, defined
  even where one term saw a successor another did not (so ``stats.conflicts`` is 0). Where the
  terms' counts agree (components of one model, or one model twice) this is exactly
  ``Σ_s' P̂ r_i``. No reward per outcome is kept: the model's rewards are its expected ones;
- the states the start reaches over **every** successor of every kept ``(s, a)``.

A successor may be a non-goal state where no ``(s, a)`` was kept (an *open* state: nothing is
known past it). It stays in the graph with no choices, and the solvers value it as unknown
(``−∞``) whenever steps remain, so no policy they return enters one before its last step: a
missing successor is never read as a dead end worth 0.

Everything is in the graph's local ids: ``indptr`` gives each state's *choices* (its kept
``(s, a)``, by action), ``outptr`` each choice's *outcomes* (by successor), CSR twice.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from app.core import graph_kernels as gk
from app.core import graph_stochastic_kernels as sk
from app.core.graph import (
    FloatArray,
    Graph,
    GraphStats,
    IntArray,
    LocalIds,
    ModelEdges,
    TermMeta,
    build_graph,
    flat_keys,
    local_states,
)


class RewardsNeededError(ValueError):
    """A stochastic model stores no reward on some edges: the Bellman residual that recovers a
    deterministic model's rewards from q needs one successor per ``(s, a)``."""

    def __init__(self, meta: TermMeta, missing: int) -> None:
        who = f"model {meta.model_id}" if meta.model_id is not None else "a term's model"
        super().__init__(
            f"{who} is of a stochastic env and stores no reward on {missing} edges: a reward "
            "cannot be recovered from q when an action has several successors (Q(s, a) mixes "
            "their rewards), so store the reward of every (s, a, s')")
        self.model_id = meta.model_id


@dataclass(frozen=True)
class StochasticGraph(LocalIds):
    """m terms' common ``(s, a)`` reachable from ``start``: choices CSR by local state,
    outcomes CSR by choice."""

    n_actions: int
    states: IntArray
    """local id -> env state id."""
    start: int
    indptr: IntArray
    """``[n + 1]``: the choices of local state ``s`` are ``indptr[s]:indptr[s+1]``, by action."""
    action: IntArray
    """``[C]``: each choice's action."""
    outptr: IntArray
    """``[C + 1]``: the outcomes of choice ``c`` are ``outptr[c]:outptr[c+1]``, by successor."""
    dst: IntArray
    """``[O]``: each outcome's local successor."""
    count: IntArray
    """``[O]``: n(s, a, s'), pooled over the terms' models."""
    prob: FloatArray
    """``[O]``: P̂(s' | s, a) = n(s, a, s') / n(s, a)."""
    reward: FloatArray
    """``[m, C]``: each term's mean reward R̂_i(s, a) of each choice, its expected reward
    (per outcome there is none: the terms' rewards of one ``(s, a, s')`` may differ in what
    they saw)."""
    q: FloatArray
    """``[m, C]``: each term's stored q of each choice (the visit-weighted mean of the q on the
    outcome rows it recorded, which a worker records as the one Q(s, a); NaN where any is
    missing)."""
    visits: IntArray
    """``[C]``: n(s, a), pooled."""
    topo: IntArray | None
    """When no cycle: local ids in reverse topological order (every successor first)."""
    max_depth: int | None
    """When no cycle: the most steps any trajectory from the start can take."""
    stats: GraphStats = field(compare=False)
    meta: tuple[TermMeta, ...] = ()

    @property
    def n_choices(self) -> int:
        return int(self.action.shape[0])

    @property
    def n_edges(self) -> int:
        """The outcomes ``(s, a, s')``: what a stochastic model stores an edge a row of."""
        return int(self.dst.shape[0])

    @property
    def n_terms(self) -> int:
        return int(self.reward.shape[0])

    @property
    def is_dag(self) -> bool:
        return self.topo is not None

    def missing_q(self) -> tuple[int, ...]:
        """Per term, how many choices have no stored q."""
        return tuple(int(n) for n in np.isnan(self.q).sum(axis=1))

    def choice_of(self, outcomes: IntArray) -> IntArray:
        """The choice of each outcome index."""
        c: IntArray = np.searchsorted(self.outptr, outcomes, side="right") - 1
        return c

    def src_of(self, choices: IntArray) -> IntArray:
        """The local state of each choice index."""
        s: IntArray = np.searchsorted(self.indptr, choices, side="right") - 1
        return s

    def composed_reward(self, weights: Sequence[float] | FloatArray) -> FloatArray:
        """``R̂_c = Σ w_i R̂_i`` of every choice."""
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n_terms,):
            raise ValueError(f"expected {self.n_terms} weights, got {w.shape}")
        return w @ self.reward

    def restrict(self, keep: NDArray[np.bool_]) -> StochasticGraph:
        """The same states with only the kept choices (and their outcomes). A DAG stays one,
        its order valid and ``max_depth`` an upper bound."""
        n_out = np.diff(self.outptr)
        out_keep = np.repeat(keep, n_out)
        src = self.src_of(np.flatnonzero(keep))
        indptr = np.searchsorted(src, np.arange(self.n_states + 1)).astype(np.int64)
        outptr = np.zeros(int(keep.sum()) + 1, dtype=np.int64)
        np.cumsum(n_out[keep], out=outptr[1:])
        return replace(self, indptr=indptr, action=self.action[keep], outptr=outptr,
                       dst=self.dst[out_keep], count=self.count[out_keep],
                       prob=self.prob[out_keep],
                       # ``compress``: C order, as the kernels are compiled for (a mask
                       # index on axis 1 gives Fortran order)
                       reward=np.compress(keep, self.reward, axis=1),
                       q=np.compress(keep, self.q, axis=1), visits=self.visits[keep])


AnyGraph = Graph | StochasticGraph
"""What a compose runs on: a deterministic model's graph or a stochastic model's."""


def _pooled(terms: Sequence[ModelEdges]) -> list[bool]:
    """Per term: does it bring its model's counts? A model that several terms compose (two of
    its components, or itself twice) is counted once: known by its id, else by its arrays
    (which its terms share)."""
    seen: set[tuple[str, int]] = set()
    out = []
    for t in terms:
        key = ("id", t.meta.model_id) if t.meta.model_id is not None else ("arrays", id(t.visits))
        out.append(key not in seen)
        seen.add(key)
    return out


def build_stochastic_graph(
    terms: Sequence[ModelEdges], n_actions: int, start: int
) -> StochasticGraph:
    """The terms' common ``(s, a)`` over the union of their successors, their pooled counts and
    per-term mean rewards, restricted to what ``start`` reaches over every successor.

    Linear in the rows when each term comes sorted by ``(src, action, dst)``: an m-way merge of
    the ``(s, a)`` groups, then one pass each for local ids, reachability, each term's means
    and (without a cycle) the heights, compiled and without the GIL. Raises
    :class:`RewardsNeededError` when a term stores no reward on some row."""
    if not terms:
        raise ValueError("a graph needs at least one term")
    if any(t.reward.ndim != 1 for t in terms):
        raise ValueError("a vector-reward model is one term per component: "
                         "pass ModelEdges.component(name)")
    for t in terms:
        missing = int(np.isnan(t.reward).sum())
        if missing:
            raise RewardsNeededError(t.meta, missing)
    src, action, dst, offsets, orders = flat_keys(terms, stochastic=True)
    rows, first, lengths, n_union = sk.merge_outcomes(src, action, dst, offsets)
    n_union, n_common = int(n_union), len(lengths)
    outptr = np.zeros(n_common + 1, dtype=np.int64)
    np.cumsum(lengths, out=outptr[1:])
    states, state_out, ldst, lstart = local_states(src, dst, first, int(start))
    choice_action = action[first[outptr[:-1]]].astype(np.int64)
    del src, action, dst
    lsrc = np.repeat(np.arange(len(states)), np.diff(state_out))  # outcomes sorted by src
    reach = gk.reachable(state_out, ldst, lstart)
    keep_choice = reach[lsrc[outptr[:-1]]]  # a choice is kept whole, with its state
    kept, lsrc, ldst, lstart_kept, _ = gk.compact(lsrc, ldst, lstart, reach)
    lstart = int(lstart_kept)
    states = states[reach]
    n = len(states)
    n_kept = int(keep_choice.sum())
    kept_outptr = np.zeros(n_kept + 1, dtype=np.int64)
    np.cumsum(lengths[keep_choice], out=kept_outptr[1:])
    choice_src = lsrc[kept_outptr[:-1]]
    indptr = gk.csr_indptr(choice_src, n)
    pooled = _pooled(terms)
    m = len(terms)
    count = np.zeros(len(kept), dtype=np.int64)
    reward = np.empty((m, n_kept))
    q = np.empty((m, n_kept))
    unsorted = np.zeros(0, dtype=np.int64)
    for i, (t, order) in enumerate(zip(terms, orders, strict=True)):
        # R̂_i(s, a): the term's own mean reward over the outcomes it saw, so that
        # Σ_s' P̂ · R̂_i = R̂_i under the pooled P̂
        ok, reward[i], q[i] = sk.term_means(
            rows[i], unsorted if order is None else order, kept, kept_outptr,
            np.ascontiguousarray(t.visits, dtype=np.int64),
            np.ascontiguousarray(t.reward, dtype=np.float64),
            np.ascontiguousarray(t.q, dtype=np.float64), count, pooled[i])
        if not ok:
            raise ValueError("a stochastic model's visits are counts n(s, a, s') ≥ 1")
    visits, prob = sk.probabilities(count, kept_outptr)
    height = gk.heights(gk.csr_indptr(lsrc, n), ldst)
    topo: IntArray | None = None
    max_depth = None
    if n and height[0] >= 0:  # no cycle (``heights`` is [-1] when there is one)
        topo = np.argsort(height, kind="stable").astype(np.int64)
        max_depth = int(height[lstart])
    return StochasticGraph(
        n_actions=n_actions, states=states, start=lstart, indptr=indptr,
        action=choice_action[keep_choice], outptr=kept_outptr, dst=ldst, count=count,
        prob=prob, reward=reward, q=q, visits=visits, topo=topo,
        max_depth=max_depth,
        stats=GraphStats(
            edges_per_term=tuple(len(t) for t in terms),
            left_out=n_union - n_common,
            conflicts=0,
            unreachable=n_common - n_kept,
            recovered=(False,) * m,
            max_residual=(None,) * m,
        ),
        meta=tuple(
            t.meta if t.meta.gamma is not None else replace(t.meta, gamma=t.gamma) for t in terms
        ),
    )


def build_any_graph(
    terms: Sequence[ModelEdges], n_actions: int, start: int, goals: IntArray
) -> AnyGraph:
    """:func:`build_stochastic_graph` when the terms' env is stochastic, else
    :func:`app.core.graph.build_graph` (every term of a compose is of one env)."""
    kinds = {t.stochastic for t in terms}
    if len(kinds) > 1:
        raise ValueError("a compose's terms are of one env: all stochastic or none")
    if kinds == {True}:
        return build_stochastic_graph(terms, n_actions, start)
    return build_graph(terms, n_actions, start, goals)


def warm_up() -> None:
    """Compile (or load from numba's cache) the stochastic build's kernels for both key dtypes,
    on two terms (one sorted, one not), a DAG and a cycle."""
    one = np.ones(3, dtype=np.int64)
    for base in (0, 2**40):
        for dst in (np.array([1, 2, 2]), np.array([0, 1, 0])):
            src = base + np.array([0, 0, 1])
            act = np.zeros(3, dtype=np.int64)
            terms = [ModelEdges(src[list(o)], act, base + dst[list(o)], np.zeros(3),
                                np.zeros(3), one, 1.0, stochastic=True)
                     for o in ([0, 1, 2], [2, 1, 0])]
            build_stochastic_graph(terms, 1, base)
