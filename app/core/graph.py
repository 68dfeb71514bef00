"""The in-memory graph a compose runs on: the edges every term recorded, CSR by source state.

States are renumbered locally. On a DAG they are numbered in reverse topological order (sinks
first, grouped into levels), so that a backward pass can walk the levels as contiguous slices of
the edge arrays; ``levels`` is ``None`` when the graph reachable from the start has a cycle.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core import graph_kernels as gk
from app.core import graph_stochastic_kernels as sk

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
AnyInt = NDArray[np.signedinteger[Any]]


@dataclass(frozen=True)
class TermMeta:
    """What a solver may need to know of how a term's model was trained."""

    model_id: int | None = None
    task: str | None = None
    algorithm: str | None = None
    """``q-learning``, ``sarsa``, ``dqn`` or ``external``."""
    gamma: float | None = None
    alpha: float | None = None
    episodes: int | None = None
    seed: int | None = None
    component: str | None = None
    """The reward component of a vector-reward model this term composes."""

    @property
    def reward_name(self) -> str | None:
        """The name of the reward this term is: its component's, else its task's."""
        return self.component if self.component is not None else self.task


class MissingQError(ValueError):
    """A term's rewards must be recovered from q, and its model stores no q on some edges."""

    def __init__(self, meta: TermMeta, missing: int, recover: int) -> None:
        who = f"model {meta.model_id}" if meta.model_id is not None else "a term's model"
        super().__init__(
            f"{who} stores no reward on {recover} edges, so they would be recovered from q by "
            f"the Bellman residual, but it stores no q on {missing} edges: store every reward, "
            "or q on every edge")
        self.model_id = meta.model_id


@dataclass(frozen=True)
class ModelEdges:
    """One model's stored edges, in env state ids. ``reward`` is NaN where none was stored;
    ``q`` is NaN where none was stored. The columns may come in any dtype that holds their
    values (a snapshot keeps the smallest exact one: q and reward too, in small integers or
    float32 when they fit).

    A vector-reward model's ``reward`` is ``[k, E]``, one row per name in ``components``;
    :meth:`component` gives the one-reward view of a term that composes one of them.
    """

    src: IntArray
    action: IntArray
    dst: IntArray
    q: FloatArray
    reward: FloatArray
    visits: IntArray
    gamma: float
    """The model's own training discount: what recovering a reward from q needs."""
    meta: TermMeta = field(default_factory=TermMeta)
    components: tuple[str, ...] = ()
    """A vector-reward model's reward names (``reward`` is then ``[k, E]``)."""
    stochastic: bool = False
    """The model's env is stochastic: rows are sorted by ``(src, action, dst)``, several may
    share ``(src, action)``, and ``visits`` is n(s, a, s'). Otherwise one row per ``(src,
    action)``, sorted by it (:mod:`app.core.graph_stochastic` builds a stochastic model's graph)."""

    def __len__(self) -> int:
        return int(self.src.shape[0])

    def component(self, name: str) -> ModelEdges:
        """The edges with one component's reward (no copy of the shared arrays)."""
        i = self.components.index(name)
        return replace(self, reward=self.reward[i], components=(),
                       meta=replace(self.meta, component=name))


@dataclass(frozen=True)
class GraphStats:
    """What building the graph kept and left out, reported with every compose."""

    edges_per_term: tuple[int, ...]
    """How many edges each term's model stored (reachable part, as loaded)."""
    left_out: int
    """Distinct ``(src, action)`` some term recorded and another did not: no composed reward
    exists for them."""
    conflicts: int
    """Edges whose ``dst`` differs between terms (inconsistent uploads): left out too."""
    unreachable: int
    """Edges every term recorded but that the start state cannot reach."""
    recovered: tuple[bool, ...]
    """Per term: rewards were recovered from q by the Bellman residual."""
    max_residual: tuple[float | None, ...] = ()
    """Per term with recovered rewards where it can tell: the largest |residual| left."""


class LocalIds:
    """Env state ids to a graph's local ids, for a graph with ``states`` (local -> env id)."""

    states: IntArray

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @cached_property
    def _by_state(self) -> tuple[IntArray, IntArray]:
        order = np.argsort(self.states)
        return self.states[order], order

    def local(self, env_states: Sequence[int] | IntArray) -> IntArray:
        """Local ids of env states, ``-1`` for those not in the graph."""
        env = np.asarray(env_states, dtype=np.int64)
        if self.n_states == 0:
            return np.full(env.shape, -1, dtype=np.int64)
        sorted_states, order = self._by_state
        pos = np.minimum(np.searchsorted(sorted_states, env), self.n_states - 1)
        return np.where(sorted_states[pos] == env, order[pos], -1)


@dataclass(frozen=True)
class Graph(LocalIds):
    """m terms' common edges reachable from ``start``, CSR by local source state."""

    n_actions: int
    states: IntArray
    """local id -> env state id."""
    start: int
    """Local id of the start state."""
    indptr: IntArray
    """``[n_local + 1]``: the edges of local state ``i`` are ``indptr[i]:indptr[i+1]``."""
    action: AnyInt
    """Each edge's action (int32 from a build where the ids fit)."""
    dst: AnyInt
    """Local id of each edge's destination (int32 from a build where the states fit)."""
    reward: FloatArray
    """``[m, E]``: each term's reward on each edge."""
    q: FloatArray
    """``[m, E]``: each term's stored Q-value on each edge."""
    visits: AnyInt
    """``[m, E]``: each term's visit count on each edge (int32 from a build where every
    count fits)."""
    levels: IntArray | None
    """On a DAG: local ids ``levels[k]:levels[k+1]`` form level k (level 0: no out-edges),
    every edge going to a lower level; ``None`` if there is a cycle."""
    max_depth: int | None
    """On a DAG: the most steps any path from the start can take."""
    stats: GraphStats = field(compare=False)
    meta: tuple[TermMeta, ...] = ()
    """Per term, how its model was trained (``gamma`` always set)."""

    @property
    def n_edges(self) -> int:
        return int(self.action.shape[0])

    @property
    def n_terms(self) -> int:
        return int(self.reward.shape[0])

    @property
    def is_dag(self) -> bool:
        return self.levels is not None

    @cached_property
    def max_out_degree(self) -> int:
        """The most edges any state has."""
        return int(np.diff(self.indptr).max(initial=0))

    def missing_q(self) -> tuple[int, ...]:
        """Per term, how many of the graph's edges have no stored q (a solver that reads q
        cannot run on a term that has any)."""
        return tuple(int(n) for n in np.isnan(self.q).sum(axis=1))

    def src_of(self, edges: IntArray) -> IntArray:
        """Local source state of each edge index."""
        src: IntArray = np.searchsorted(self.indptr, edges, side="right") - 1
        return src

    def composed_reward(self, weights: Sequence[float] | FloatArray) -> FloatArray:
        """``r_c = Σ w_i r_i`` on every edge."""
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n_terms,):
            raise ValueError(f"expected {self.n_terms} weights, got {w.shape}")
        return w @ self.reward


def recover_rewards(edges: ModelEdges, goals: IntArray) -> tuple[FloatArray, float | None]:
    """Rewards from the Bellman residual ``r = Q(s,a) − γ·max_a' Q(s',a')`` where none stored.

    Goals bootstrap 0, and so does a ``dst`` with no stored out-edge (nothing is known past
    it). Returns the rewards and, where edges carried both a reward and a q, the largest
    difference between stored and recovered reward (``None`` if none did): how far the
    Q-table is from satisfying the Bellman equation.
    """
    have = ~np.isnan(edges.reward)
    missing_q = int(np.isnan(edges.q).sum())
    if missing_q:
        raise MissingQError(edges.meta, missing_q, int((~have).sum()))
    span = int(max(edges.src.max(initial=-1), edges.dst.max(initial=-1))) + 1
    if span <= 4 * len(edges) + 4096:  # ids dense enough to index a table by
        src, dst, n = edges.src, edges.dst, span
        goal_ids = goals[goals < n]
    else:  # sparse ids (one edge 0 → 2⁴⁰): number the states present, not the span
        states, local = np.unique(np.concatenate([edges.src, edges.dst]), return_inverse=True)
        src, dst, n = local[:len(edges)], local[len(edges):], len(states)
        goal_ids = np.flatnonzero(np.isin(states, goals))
    best = np.full(n, -np.inf)
    np.maximum.at(best, src, edges.q)
    best[~np.isfinite(best)] = 0.0
    best[goal_ids] = 0.0
    recovered = edges.q - edges.gamma * best[dst]
    residual = float(np.abs(edges.reward[have] - recovered[have]).max()) if have.any() else None
    return np.where(have, edges.reward, recovered), residual


INT32 = np.iinfo(np.int32)
DENSE_SPAN = 4
"""Env ids spanning at most this many times the edges (plus a page) are numbered by a table
over the span; sparser ids by a sort."""


def flat_keys(terms: Sequence[ModelEdges], stochastic: bool = False
              ) -> tuple[AnyInt, AnyInt, AnyInt, IntArray, list[IntArray | None]]:
    """Every term's ``(src, action, dst)`` sorted by ``(src, action)`` (``stochastic``: by
    ``(src, action, dst)``, several rows a key), one after the other in flat arrays, their
    offsets, and per term the order that sorts it (``None`` when it is sorted already, as a
    snapshot or the edge table hands it over)."""
    offsets = np.zeros(len(terms) + 1, dtype=np.int64)
    np.cumsum([len(t) for t in terms], out=offsets[1:])
    # int32 where every id fits (the build's largest temporaries, halved), else int64: one
    # of two dtypes, whatever the terms bring, so that the kernels are compiled for two only
    key: np.dtype[np.signedinteger[Any]] = np.dtype(np.int32)
    for t in terms:
        for c in (t.src, t.action, t.dst):
            if np.asarray(c).dtype.itemsize > 4 and len(c) and (
                    int(c.max()) > INT32.max or int(c.min()) < INT32.min):
                key = np.dtype(np.int64)
    flat = [np.concatenate([np.asarray(getattr(t, c)) for t in terms], dtype=key,
                           casting="unsafe") for c in ("src", "action", "dst")]
    src, action, dst = flat
    orders: list[IntArray | None] = []
    def ordered(part: slice) -> bool:
        if stochastic:
            return bool(sk.sorted_unique_outcomes(src[part], action[part], dst[part]))
        return bool(gk.sorted_unique_keys(src[part], action[part]))

    for i in range(len(terms)):
        part = slice(offsets[i], offsets[i + 1])
        if ordered(part):
            orders.append(None)
            continue
        order: IntArray = np.lexsort(((dst[part],) if stochastic else ())
                                     + (action[part], src[part]))
        for column in flat:
            column[part] = column[part][order]
        if not ordered(part):
            raise ValueError("a term records some (src, action" + (", dst" if stochastic else "")
                             + ") twice")
        orders.append(order)
    return src, action, dst, offsets, orders


def local_states(
    src: AnyInt, dst: AnyInt, first: AnyInt, start: int
) -> tuple[IntArray, IntArray, AnyInt, int]:
    """The edges ``first`` picks out of ``src``/``dst`` (sources ascending), in local ids
    ascending with the env id: ``(states, indptr, ldst, lstart)``, CSR by local source,
    ``ldst`` int32 where the states fit."""
    lo, hi = start, start
    if len(first):
        # the picked ids' range: the flat arrays' bounds every pick lies within
        lo = min(lo, int(src.min()), int(dst.min()))
        hi = max(hi, int(src.max()), int(dst.max()))
    like: AnyInt = np.empty(0, dtype=np.int32 if 2 * len(first) < INT32.max else np.int64)
    if hi - lo + 1 <= DENSE_SPAN * (len(first) + 1) + 4096:
        states, indptr, ldst, lstart = gk.dense_csr(src, dst, first, start, lo, hi - lo + 1,
                                                    like)
        return states, indptr, ldst, int(lstart)
    psrc, pdst = src[first], dst[first]
    states = np.unique(np.concatenate([psrc, pdst, np.array([start], dtype=np.int64)]))
    indptr = gk.csr_indptr(np.searchsorted(states, psrc), len(states))
    return (states, indptr, np.searchsorted(states, pdst).astype(like.dtype),
            int(np.searchsorted(states, start)))


def build_graph(
    terms: Sequence[ModelEdges], n_actions: int, start: int, goals: IntArray
) -> Graph:
    """Join the terms' edges on ``(src, action)``, keep what the start reaches, order it.

    Linear in the edges when each term comes sorted by ``(src, action)``: an m-way merge, then
    one pass for the local ids, reachability and the topological levels together (two
    sequential sweeps when every reached edge goes to a higher id, else one depth-first pass
    from the start), one that moves the kept edges into level order, and one gather per value
    column (compiled or numpy, without the GIL). A term that is not sorted is sorted first.

    Each term has one reward: a vector-reward model enters as one term per component it
    composes (:meth:`ModelEdges.component`). Raises :class:`MissingQError` when rewards must
    be recovered from a q that is not stored."""
    if not terms:
        raise ValueError("a graph needs at least one term")
    if any(t.reward.ndim != 1 for t in terms):
        raise ValueError("a vector-reward model is one term per component: "
                         "pass ModelEdges.component(name)")
    if any(t.stochastic for t in terms):
        raise ValueError("a stochastic model's graph is app.core.graph_stochastic's "
                         "(build_any_graph)")
    recovered: list[bool] = []
    residuals: list[float | None] = []
    rewards: list[FloatArray] = []
    for t in terms:
        reward = t.reward
        missing = bool(np.isnan(reward).any())
        residual = None
        if missing:
            reward, residual = recover_rewards(t, goals)
        recovered.append(missing)
        residuals.append(residual)
        rewards.append(reward)
    src, action, dst, offsets, orders = flat_keys(terms)
    shortest = min(len(t) for t in terms)
    # int32 rows where every term's rows fit, and its visits, which the rows become in the
    # graph: the build's largest temporary, halved
    narrow = max(len(t) for t in terms) <= INT32.max and all(
        np.can_cast(np.asarray(t.visits).dtype, np.int32) for t in terms)
    rows = np.empty((len(terms), shortest), dtype=np.int32 if narrow else np.int64)
    n_common, n_union, conflicts = (int(v) for v in gk.merge_join(src, action, dst, offsets,
                                                                    rows))
    # the kernels read ``rows`` only where ``indptr`` points (its first ``n_common`` columns):
    # passed whole, it keeps the C layout the start-up warm-up compiles them for
    states, indptr, ldst, lstart = local_states(src, dst, rows[0, :n_common], int(start))
    del src, dst  # done with: freed before the outputs are allocated
    # what the start reaches and, without a cycle, each state's level: two sweeps when the
    # edges go up, else one depth-first pass
    height, acyclic = gk.forward_heights(indptr, ldst, lstart)
    if not acyclic:
        height, acyclic = gk.reached_heights(indptr, ldst, lstart)
    levels: IntArray | None = None
    max_depth = None
    if acyclic:
        max_depth = int(height[lstart])
        perm, inverse, levels = gk.renumber(height)
    else:  # reached states in the order they have: by env id
        perm, inverse, _ = gk.renumber(gk.reachable(indptr, ldst, lstart).astype(np.int64) - 1)
    del height
    dst_like: AnyInt = np.empty(0, dtype=np.int32 if len(perm) <= INT32.max else np.int64)
    indptr, ldst, graph_action, edge_rows = gk.gather_edges(indptr, ldst, perm, inverse, rows,
                                                            action, dst_like)
    del rows, action
    # what ``Graph.local`` would sort ``states`` for, in one pass: the reached states'
    # env ids ascending (the local ids before the reordering ascend with them), their new ids
    reached = np.flatnonzero(inverse >= 0)
    by_state = (states[reached], inverse[reached])
    lstart, states = int(inverse[lstart]), states[perm]
    del perm, inverse, reached
    m, n_edges = len(terms), len(ldst)
    reward, q = np.empty((m, n_edges)), np.empty((m, n_edges))
    # each row of ``edge_rows`` becomes its term's visits once its other columns are read
    visits = edge_rows
    # numpy's gathers release the GIL as the kernels do
    for i, (t, sort_order) in enumerate(zip(terms, orders, strict=True)):
        r = edge_rows[i]  # term i's row of every graph edge
        if sort_order is not None:
            _take(sort_order, r, r)  # in the term's own order
        _take(rewards[i], r, reward[i])
        _take(t.q, r, q[i])
        _take(np.asarray(t.visits), r, r)
    graph = Graph(
        n_actions=n_actions,
        states=states,
        start=lstart,
        indptr=indptr,
        action=graph_action,
        dst=ldst,
        reward=reward,
        q=q,
        visits=visits,
        levels=levels,
        max_depth=max_depth,
        stats=GraphStats(
            edges_per_term=tuple(len(t) for t in terms),
            left_out=n_union - n_common - conflicts,
            conflicts=conflicts,
            unreachable=n_common - n_edges,
            recovered=tuple(recovered),
            max_residual=tuple(residuals),
        ),
        meta=tuple(
            t.meta if t.meta.gamma is not None else replace(t.meta, gamma=t.gamma) for t in terms
        ),
    )
    graph.__dict__["_by_state"] = by_state  # the cached property, computed without a sort
    return graph


TAKE_CHUNK = 1 << 20
"""Rows a gather takes at once: numpy gathers through an intp copy of the indices and, across
dtypes, a temporary of the output, whole (80 MB each at 10⁷ int32 rows); a chunk's are 8 MB."""


def _take(column: NDArray[Any], rows: AnyInt, out: NDArray[Any]) -> None:
    """``out[:] = column[rows]`` a chunk at a time (``out`` may be ``rows`` itself), without a
    temporary of the output where the dtypes agree (``clip``: the rows are in range, and
    ``raise`` would buffer the whole output)."""
    direct = column.dtype == out.dtype and not np.may_share_memory(rows, out)
    for lo in range(0, len(rows), TAKE_CHUNK):
        part = slice(lo, lo + TAKE_CHUNK)
        if direct:
            np.take(column, rows[part], out=out[part], mode="clip")
        else:
            out[part] = column[rows[part]]


def warm_up() -> None:
    """Compile (or load from numba's cache) the build's kernels for both key dtypes and both
    row dtypes, on two terms (one sorted, one not), a DAG and a cycle, so that no request pays
    for it."""
    for base, visits in itertools.product((0, 2**40), (np.int8, np.int64)):
        # int32 or int64 keys; int32 rows (a snapshot's small visits) or int64 (the edge table's)
        one = np.ones(2, dtype=visits)
        for dst in (np.array([1, 2]), np.array([1, 0])):
            terms = [ModelEdges(base + np.array(s), np.zeros(2, dtype=np.int64),
                                base + dst[list(s)], np.zeros(2), np.zeros(2), one, 1.0)
                     for s in ([0, 1], [1, 0])]
            build_graph(terms, 1, base, np.array([base + 2]))


def _gather(indptr: IntArray, targets: IntArray, frontier: IntArray) -> IntArray:
    """The targets of every edge leaving ``frontier``, in one vectorized gather."""
    lo, hi = indptr[frontier], indptr[frontier + 1]
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64)
    offsets = np.repeat(lo - np.cumsum(counts) + counts, counts)
    gathered: IntArray = targets[np.arange(total) + offsets]
    return gathered


def _longest_from(indptr: IntArray, dst: IntArray, levels: IntArray, start: int) -> int:
    """Most edges on any path from ``start`` (local ids in level order), by a backward pass."""
    height = np.zeros(len(indptr) - 1, dtype=np.int64)
    for k in range(1, len(levels) - 1):
        s0, s1 = int(levels[k]), int(levels[k + 1])
        e0, e1 = int(indptr[s0]), int(indptr[s1])
        height[s0:s1] = 1 + np.maximum.reduceat(height[dst[e0:e1]], indptr[s0:s1] - e0)
    return int(height[start])
