"""The compiled passes of :func:`app.graph.build_graph`, each linear in the edges it reads.

Every kernel releases the GIL (``nogil``), so a build in one thread leaves the others running.
The inputs are each term's edges sorted by ``(src, action)`` — how a snapshot and the edge
table's primary key hold them — so joining the terms is a merge, not a sort or a hash.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
AnyInt = NDArray[np.integer]
BoolArray = NDArray[np.bool_]


@njit(nogil=True, cache=True)
def sorted_unique_keys(src: AnyInt, action: AnyInt) -> bool:
    """Whether ``(src, action)`` is strictly increasing: sorted, with no key twice."""
    for i in range(1, len(src)):
        if src[i] < src[i - 1] or (src[i] == src[i - 1] and action[i] <= action[i - 1]):
            return False
    return True


@njit(nogil=True, cache=True)
def merge_join(src: IntArray, action: IntArray, dst: IntArray, offsets: IntArray):  # type: ignore[no-untyped-def]
    """An m-way merge of the terms' sorted keys; term i's edges are ``offsets[i]:offsets[i+1]``
    of the flat arrays.

    Returns ``(rows, n_union, conflicts)``: ``rows[i, j]`` is term i's row (within the term) of
    the j-th key every term recorded with the same ``dst``, keys ascending; ``n_union`` counts
    the distinct keys any term recorded, ``conflicts`` those every term recorded with
    differing ``dst``.
    """
    m = len(offsets) - 1
    pos = offsets[:-1].copy()
    end = offsets[1:]
    shortest = end[0] - pos[0]
    for i in range(1, m):
        shortest = min(shortest, end[i] - pos[i])
    rows = np.empty((m, shortest), dtype=np.int64)
    n_common = 0
    n_union = 0
    conflicts = 0
    while True:
        best = -1  # the term whose head holds the least key
        for i in range(m):
            p = pos[i]
            if p < end[i] and (best < 0 or src[p] < src[pos[best]] or (
                    src[p] == src[pos[best]] and action[p] < action[pos[best]])):
                best = i
        if best < 0:
            break
        bs, ba = src[pos[best]], action[pos[best]]
        n_union += 1
        present = 0
        agree = True
        d = dst[pos[best]]
        for i in range(m):
            p = pos[i]
            if p < end[i] and src[p] == bs and action[p] == ba:
                present += 1
                agree &= dst[p] == d
                pos[i] = p + 1
        if present == m:
            if agree:
                for i in range(m):
                    rows[i, n_common] = pos[i] - 1 - offsets[i]
                n_common += 1
            else:
                conflicts += 1
    return rows[:, :n_common], n_union, conflicts


@njit(nogil=True, cache=True)
def dense_states(src: AnyInt, dst: AnyInt, start: int, lo: int, span: int):  # type: ignore[no-untyped-def]
    """Local ids for env ids in ``[lo, lo + span)``, ascending with the env id (what
    ``np.unique`` + ``searchsorted`` give), by one table of ``span`` entries instead of a sort.

    Returns ``(states, lsrc, ldst, lstart)``.
    """
    local = np.zeros(span, dtype=np.int64)
    local[start - lo] = 1
    for i in range(len(src)):
        local[src[i] - lo] = 1
        local[dst[i] - lo] = 1
    n = 0
    for k in range(span):
        if local[k]:
            local[k] = n
            n += 1
        else:
            local[k] = -1
    states = np.empty(n, dtype=np.int64)
    for k in range(span):
        if local[k] >= 0:
            states[local[k]] = k + lo
    lsrc = np.empty(len(src), dtype=np.int64)
    ldst = np.empty(len(src), dtype=np.int64)
    for i in range(len(src)):
        lsrc[i] = local[src[i] - lo]
        ldst[i] = local[dst[i] - lo]
    return states, lsrc, ldst, local[start - lo]


@njit(nogil=True, cache=True)
def csr_indptr(lsrc: IntArray, n: int) -> IntArray:
    """Offsets of each state's edges; ``lsrc`` is non-decreasing."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(len(lsrc)):
        indptr[lsrc[i] + 1] += 1
    for s in range(n):
        indptr[s + 1] += indptr[s]
    return indptr


@njit(nogil=True, cache=True)
def reachable(indptr: IntArray, ldst: IntArray, start: int) -> BoolArray:
    """States ``start`` reaches, by one depth-first pass with an explicit stack."""
    n = len(indptr) - 1
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    seen[start] = True
    stack[0] = start
    top = 1
    while top:
        top -= 1
        s = stack[top]
        for e in range(indptr[s], indptr[s + 1]):
            d = ldst[e]
            if not seen[d]:
                seen[d] = True
                stack[top] = d
                top += 1
    return seen


@njit(nogil=True, cache=True)
def compact(
    lsrc: IntArray, ldst: IntArray, start: int, reach: BoolArray
) -> tuple[IntArray, IntArray, IntArray, int, IntArray]:
    """Keep the edges out of reached states and renumber the reached states densely (in the
    same order). Returns ``(kept edge indices, lsrc, ldst, lstart, renumber)``."""
    n = len(reach)
    renumber = np.full(n, -1, dtype=np.int64)
    k = 0
    for s in range(n):
        if reach[s]:
            renumber[s] = k
            k += 1
    n_kept = 0
    for i in range(len(lsrc)):
        if reach[lsrc[i]]:
            n_kept += 1
    kept = np.empty(n_kept, dtype=np.int64)
    nsrc = np.empty(n_kept, dtype=np.int64)
    ndst = np.empty(n_kept, dtype=np.int64)
    j = 0
    for i in range(len(lsrc)):
        if reach[lsrc[i]]:
            kept[j] = i
            nsrc[j] = renumber[lsrc[i]]
            ndst[j] = renumber[ldst[i]]
            j += 1
    return kept, nsrc, ndst, renumber[start], renumber


@njit(nogil=True, cache=True)
def heights(indptr: IntArray, ldst: IntArray) -> IntArray:
    """Each state's longest path to a state without out-edges (its topological level), by one
    iterative depth-first pass; ``[-1]`` when a cycle makes it undefined."""
    n = len(indptr) - 1
    height = np.full(n, -1, dtype=np.int64)
    on_stack = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    nexte = np.empty(n, dtype=np.int64)
    for root in range(n):
        if height[root] >= 0:
            continue
        top = 0
        stack[0] = root
        nexte[0] = indptr[root]
        on_stack[root] = True
        while top >= 0:
            s = stack[top]
            e = nexte[top]
            if e < indptr[s + 1]:
                nexte[top] = e + 1
                d = ldst[e]
                if on_stack[d]:
                    return np.full(1, -1, dtype=np.int64)
                if height[d] < 0:
                    top += 1
                    stack[top] = d
                    nexte[top] = indptr[d]
                    on_stack[d] = True
                continue
            h = 0
            for f in range(indptr[s], indptr[s + 1]):
                if height[ldst[f]] + 1 > h:
                    h = height[ldst[f]] + 1
            height[s] = h
            on_stack[s] = False
            top -= 1
    return height


@njit(nogil=True, cache=True)
def level_order(  # type: ignore[no-untyped-def]
    indptr: IntArray, height: IntArray, ldst: IntArray, edge: IntArray
):
    """States by level, ascending ids within a level (a stable counting sort), and the edges
    moved with their sources. Returns ``(perm, levels, inverse, ldst, edge, indptr)`` in the
    new numbering: ``perm[new] = old``, ``levels`` the offsets of each level, ``ldst`` the
    edges' new destinations, ``edge`` what each edge was in ``edge``."""
    n = len(height)
    n_levels = 0
    for s in range(n):
        if height[s] + 1 > n_levels:
            n_levels = height[s] + 1
    levels = np.zeros(n_levels + 1, dtype=np.int64)
    for s in range(n):
        levels[height[s] + 1] += 1
    for k in range(n_levels):
        levels[k + 1] += levels[k]
    fill = levels[:-1].copy()
    perm = np.empty(n, dtype=np.int64)
    inverse = np.empty(n, dtype=np.int64)
    for s in range(n):
        h = height[s]
        perm[fill[h]] = s
        inverse[s] = fill[h]
        fill[h] += 1
    new_indptr = np.zeros(n + 1, dtype=np.int64)
    for t in range(n):
        s = perm[t]
        new_indptr[t + 1] = new_indptr[t] + indptr[s + 1] - indptr[s]
    new_ldst = np.empty(indptr[n], dtype=np.int64)
    new_edge = np.empty(indptr[n], dtype=np.int64)
    for t in range(n):
        s = perm[t]
        base = new_indptr[t] - indptr[s]
        for e in range(indptr[s], indptr[s + 1]):
            new_ldst[base + e] = inverse[ldst[e]]
            new_edge[base + e] = edge[e]
    return perm, levels, inverse, new_ldst, new_edge, new_indptr
