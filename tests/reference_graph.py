"""The graph build as it was before the linear-time one (np.unique frontiers, a sort per term):
the reference the new :func:`app.core.graph.build_graph` is property-tested against."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from app.core.graph import Graph, GraphStats, IntArray, ModelEdges, recover_rewards


def reference_build_graph(
    terms: Sequence[ModelEdges], n_actions: int, start: int, goals: IntArray
) -> Graph:
    """Join the terms' edges on ``(src, action)``, keep what the start reaches, order it."""
    if not terms:
        raise ValueError("a graph needs at least one term")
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
