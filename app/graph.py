"""The in-memory graph a compose runs on: the edges every term recorded, CSR by source state.

States are renumbered locally. On a DAG they are numbered in reverse topological order (sinks
first, grouped into levels), so that a backward pass can walk the levels as contiguous slices of
the edge arrays; ``levels`` is ``None`` when the graph reachable from the start has a cycle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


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
    ``q`` is NaN where none was stored.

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


@dataclass(frozen=True)
class Graph:
    """m terms' common edges reachable from ``start``, CSR by local source state."""

    n_actions: int
    states: IntArray
    """local id -> env state id."""
    start: int
    """Local id of the start state."""
    indptr: IntArray
    """``[n_local + 1]``: the edges of local state ``i`` are ``indptr[i]:indptr[i+1]``."""
    action: IntArray
    dst: IntArray
    """Local id of each edge's destination."""
    reward: FloatArray
    """``[m, E]``: each term's reward on each edge."""
    q: FloatArray
    """``[m, E]``: each term's stored Q-value on each edge."""
    visits: IntArray
    """``[m, E]``: each term's visit count on each edge."""
    levels: IntArray | None
    """On a DAG: local ids ``levels[k]:levels[k+1]`` form level k (level 0: no out-edges),
    every edge going to a lower level; ``None`` if there is a cycle."""
    max_depth: int | None
    """On a DAG: the most steps any path from the start can take."""
    stats: GraphStats = field(compare=False)
    meta: tuple[TermMeta, ...] = ()
    """Per term, how its model was trained (``gamma`` always set)."""

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.action.shape[0])

    @property
    def n_terms(self) -> int:
        return int(self.reward.shape[0])

    @property
    def is_dag(self) -> bool:
        return self.levels is not None

    def missing_q(self) -> tuple[int, ...]:
        """Per term, how many of the graph's edges have no stored q (a solver that reads q
        cannot run on a term that has any)."""
        return tuple(int(n) for n in np.isnan(self.q).sum(axis=1))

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


def build_graph(
    terms: Sequence[ModelEdges], n_actions: int, start: int, goals: IntArray
) -> Graph:
    """Join the terms' edges on ``(src, action)``, keep what the start reaches, order it.

    Each term has one reward: a vector-reward model enters as one term per component it
    composes (:meth:`ModelEdges.component`). Raises :class:`MissingQError` when rewards must
    be recovered from a q that is not stored."""
    if not terms:
        raise ValueError("a graph needs at least one term")
    if any(t.reward.ndim != 1 for t in terms):
        raise ValueError("a vector-reward model is one term per component: "
                         "pass ModelEdges.component(name)")
    keyed = []
    recovered: list[bool] = []
    residuals: list[float | None] = []
    for t in terms:
        key = t.src * n_actions + t.action
        order = np.argsort(key, kind="stable")
        reward = t.reward
        missing = bool(np.isnan(reward).any())
        residual = None
        if missing:
            reward, residual = recover_rewards(t, goals)
        recovered.append(missing)
        residuals.append(residual)
        keyed.append((key[order], order, reward[order]))
    common = keyed[0][0]
    for key, _, _ in keyed[1:]:
        common = np.intersect1d(common, key, assume_unique=True)
    recorded = keyed[0][0]
    for key, _, _ in keyed[1:]:
        recorded = np.union1d(recorded, key)
    left_out = len(recorded) - len(common)

    idx = [np.searchsorted(key, common) for key, _, _ in keyed]
    rows = [order[i] for (_, order, _), i in zip(keyed, idx, strict=True)]
    dst = terms[0].dst[rows[0]]
    agree = np.ones(len(common), dtype=bool)
    for t, r in zip(terms[1:], rows[1:], strict=True):
        agree &= t.dst[r] == dst
    conflicts = int((~agree).sum())
    common, dst = common[agree], dst[agree]
    idx = [i[agree] for i in idx]
    rows = [r[agree] for r in rows]
    src = common // n_actions
    action = common % n_actions

    reward = np.vstack([kr[i] for (_, _, kr), i in zip(keyed, idx, strict=True)])
    q = np.vstack([t.q[r] for t, r in zip(terms, rows, strict=True)])
    visits = np.vstack([t.visits[r] for t, r in zip(terms, rows, strict=True)])

    states = np.unique(np.concatenate([src, dst, np.array([start], dtype=np.int64)]))
    lsrc = np.searchsorted(states, src)
    ldst = np.searchsorted(states, dst)
    lstart = int(np.searchsorted(states, start))
    reach = _reachable(lsrc, ldst, len(states), lstart)
    keep = reach[lsrc]
    unreachable = int((~keep).sum())
    kept_states = np.flatnonzero(reach)
    renumber = np.full(len(states), -1, dtype=np.int64)
    renumber[kept_states] = np.arange(len(kept_states))
    lsrc, ldst = renumber[lsrc[keep]], renumber[ldst[keep]]
    action, reward, q, visits = action[keep], reward[:, keep], q[:, keep], visits[:, keep]
    states, lstart = states[kept_states], int(renumber[lstart])

    n = len(states)
    perm, levels = _topological_levels(lsrc, ldst, n)
    max_depth = None
    if perm is not None and levels is not None:
        inverse = np.empty(n, dtype=np.int64)
        inverse[perm] = np.arange(n)
        lsrc, ldst, lstart = inverse[lsrc], inverse[ldst], int(inverse[lstart])
        states = states[perm]
    order = np.lexsort((action, lsrc))
    lsrc, ldst, action = lsrc[order], ldst[order], action[order]
    reward, q, visits = reward[:, order], q[:, order], visits[:, order]
    indptr = np.searchsorted(lsrc, np.arange(n + 1)).astype(np.int64)
    if levels is not None:
        max_depth = _longest_from(indptr, ldst, levels, lstart)
    return Graph(
        n_actions=n_actions,
        states=states,
        start=lstart,
        indptr=indptr,
        action=action,
        dst=ldst,
        reward=reward,
        q=q,
        visits=visits,
        levels=levels,
        max_depth=max_depth,
        stats=GraphStats(
            edges_per_term=tuple(len(t) for t in terms),
            left_out=int(left_out),
            conflicts=conflicts,
            unreachable=unreachable,
            recovered=tuple(recovered),
            max_residual=tuple(residuals),
        ),
        meta=tuple(
            t.meta if t.meta.gamma is not None else replace(t.meta, gamma=t.gamma) for t in terms
        ),
    )


def _csr(src: IntArray, dst: IntArray, n: int) -> tuple[IntArray, IntArray]:
    order = np.argsort(src, kind="stable")
    indptr = np.searchsorted(src[order], np.arange(n + 1)).astype(np.int64)
    return indptr, dst[order]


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


def _reachable(src: IntArray, dst: IntArray, n: int, start: int) -> NDArray[np.bool_]:
    indptr, targets = _csr(src, dst, n)
    seen = np.zeros(n, dtype=bool)
    seen[start] = True
    frontier = np.array([start], dtype=np.int64)
    while len(frontier):
        nxt = np.unique(_gather(indptr, targets, frontier))
        frontier = nxt[~seen[nxt]]
        seen[frontier] = True
    return seen


def _topological_levels(
    src: IntArray, dst: IntArray, n: int
) -> tuple[IntArray | None, IntArray | None]:
    """Kahn's algorithm on the reversed graph, a level at a time: level 0 has no out-edges,
    level k only edges into levels < k. ``(None, None)`` if a cycle remains."""
    outdeg = np.bincount(src, minlength=n)
    pred_ptr, preds = _csr(dst, src, n)
    frontier = np.flatnonzero(outdeg == 0)
    order = [frontier]
    sizes = [len(frontier)]
    done = len(frontier)
    while len(frontier):
        sources = _gather(pred_ptr, preds, frontier)
        if len(sources) == 0:
            break
        u, c = np.unique(sources, return_counts=True)
        outdeg[u] -= c
        frontier = u[outdeg[u] == 0]
        if len(frontier):
            order.append(frontier)
            sizes.append(len(frontier))
            done += len(frontier)
    if done < n:
        return None, None
    perm = np.concatenate(order) if order else np.empty(0, dtype=np.int64)
    levels = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    return perm, levels


def _longest_from(indptr: IntArray, dst: IntArray, levels: IntArray, start: int) -> int:
    """Most edges on any path from ``start`` (local ids in level order), by a backward pass."""
    height = np.zeros(len(indptr) - 1, dtype=np.int64)
    for k in range(1, len(levels) - 1):
        s0, s1 = int(levels[k]), int(levels[k + 1])
        e0, e1 = int(indptr[s0]), int(indptr[s1])
        height[s0:s1] = 1 + np.maximum.reduceat(height[dst[e0:e1]], indptr[s0:s1] - e0)
    return int(height[start])
