"""The compiled passes of :func:`app.core.graph.build_graph`, each linear in the edges it reads.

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
def least_head(src: AnyInt, action: AnyInt, pos: AnyInt, end: AnyInt) -> int:
    """The term whose next row (``pos``, before ``end``) holds the least ``(src, action)`` in an
    m-way merge of sorted terms; ``-1`` when every term is used up."""
    best = -1
    for i in range(len(pos)):
        p = pos[i]
        if p < end[i] and (best < 0 or src[p] < src[pos[best]] or (
                src[p] == src[pos[best]] and action[p] < action[pos[best]])):
            best = i
    return best


@njit(nogil=True, cache=True)
def merge_join(src: AnyInt, action: AnyInt, dst: AnyInt, offsets: IntArray,
               rows: AnyInt) -> tuple[int, int, int]:
    """An m-way merge of the terms' sorted keys; term i's edges are ``offsets[i]:offsets[i+1]``
    of the flat arrays.

    Fills ``rows`` (``[m, ≥ the shortest term]``, of an integer dtype that holds every row):
    ``rows[i, j]`` is term i's row (within the term) of the j-th key every term recorded with
    the same ``dst``, keys ascending. Returns ``(n_common, n_union, conflicts)``: how many
    such keys, the distinct keys any term recorded, and those every term recorded with
    differing ``dst``.
    """
    m = len(offsets) - 1
    pos = offsets[:-1].copy()
    end = offsets[1:]
    n_common = 0
    n_union = 0
    conflicts = 0
    while True:
        best = least_head(src, action, pos, end)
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
    return n_common, n_union, conflicts


@njit(nogil=True, cache=True)
def dense_csr(src: AnyInt, dst: AnyInt, first: AnyInt, start: int, lo: int, span: int,  # type: ignore[no-untyped-def]
              dst_like: AnyInt):
    """Local ids for the env ids of the edges ``first`` picks out of ``src``/``dst``, all in
    ``[lo, lo + span)``, ascending with the env id (what ``np.unique`` + ``searchsorted``
    give), by one table of ``span`` entries instead of a sort; the edges' sources ascend.

    Returns ``(states, indptr, ldst, lstart)``: the CSR offsets straight from the table, and
    ``ldst`` in ``dst_like``'s dtype, so that neither the picked ids nor the local sources
    are ever copied out whole (at 10⁷ edges a term, 200 MB less while this step runs).
    """
    local = np.zeros(span, dtype=np.int64)
    local[start - lo] = 1
    for e in first:
        local[src[e] - lo] = 1
        local[dst[e] - lo] = 1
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
    indptr = np.zeros(n + 1, dtype=np.int64)
    ldst = np.empty(len(first), dtype=dst_like.dtype)
    for j in range(len(first)):
        e = first[j]
        indptr[local[src[e] - lo] + 1] += 1
        ldst[j] = local[dst[e] - lo]
    for k in range(n):
        indptr[k + 1] += indptr[k]
    return states, indptr, ldst, local[start - lo]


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
def _depth_first_heights(indptr: IntArray, ldst: IntArray, root: int, height: IntArray,
                         on_stack: NDArray[np.bool_], stack: IntArray, nexte: IntArray) -> bool:
    """Give every state ``root`` reaches (and no earlier pass did) its height — its longest
    path to a state without out-edges — by an iterative depth-first pass; ``False`` as soon as
    a cycle makes heights undefined."""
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
                return False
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
    return True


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
        if height[root] < 0 and not _depth_first_heights(indptr, ldst, root, height, on_stack,
                                                         stack, nexte):
            return np.full(1, -1, dtype=np.int64)
    return height


@njit(nogil=True, cache=True)
def forward_heights(indptr: IntArray, ldst: IntArray, start: int) -> tuple[IntArray, bool]:
    """:func:`reached_heights` in two sequential sweeps when every edge ``start`` reaches goes
    to a higher id (ascending ids are then a topological order: a grid moving right and down,
    states numbered by time): reached states forward, heights backward. ``(empty, False)``
    as soon as a reached edge goes down (or to itself): the depth-first pass decides then."""
    n = len(indptr) - 1
    reach = np.zeros(n, dtype=np.bool_)
    reach[start] = True
    for s in range(start, n):
        if reach[s]:
            for e in range(indptr[s], indptr[s + 1]):
                if ldst[e] <= s:
                    return np.empty(0, dtype=np.int64), False
                reach[ldst[e]] = True
    height = np.full(n, -1, dtype=np.int64)
    for s in range(n - 1, start - 1, -1):
        if reach[s]:
            h = 0
            for e in range(indptr[s], indptr[s + 1]):
                if height[ldst[e]] + 1 > h:
                    h = height[ldst[e]] + 1
            height[s] = h
    return height, True


@njit(nogil=True, cache=True)
def reached_heights(indptr: IntArray, ldst: IntArray, start: int) -> tuple[IntArray, bool]:
    """Reachability and topological levels in one pass: an iterative depth-first pass from
    ``start`` giving each reached state its height (its longest path to a state without
    out-edges), ``-1`` for a state ``start`` does not reach. Returns ``(height, True)``, or
    ``(empty, False)`` as soon as a cycle makes heights undefined."""
    n = len(indptr) - 1
    height = np.full(n, -1, dtype=np.int64)
    on_stack = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    nexte = np.empty(n, dtype=np.int64)
    if not _depth_first_heights(indptr, ldst, start, height, on_stack, stack, nexte):
        return np.empty(0, dtype=np.int64), False
    return height, True


@njit(nogil=True, cache=True)
def renumber(key: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """The states with ``key ≥ 0`` by ascending key, ascending ids within a key (a stable
    counting sort); the others dropped. Returns ``(perm, inverse, bounds)``: ``perm[new] =
    old``, ``inverse[old] = new`` (``-1`` if dropped), states of key k at
    ``bounds[k]:bounds[k+1]``."""
    n = len(key)
    n_keys = 0
    for s in range(n):
        if key[s] + 1 > n_keys:
            n_keys = key[s] + 1
    bounds = np.zeros(n_keys + 1, dtype=np.int64)
    for s in range(n):
        if key[s] >= 0:
            bounds[key[s] + 1] += 1
    for k in range(n_keys):
        bounds[k + 1] += bounds[k]
    fill = bounds[:-1].copy()
    perm = np.empty(bounds[n_keys], dtype=np.int64)
    inverse = np.full(n, -1, dtype=np.int64)
    for s in range(n):
        k = key[s]
        if k >= 0:
            perm[fill[k]] = s
            inverse[s] = fill[k]
            fill[k] += 1
    return perm, inverse, bounds


@njit(nogil=True, cache=True)
def gather_edges(  # type: ignore[no-untyped-def]
    indptr: IntArray, ldst: IntArray, perm: IntArray, inverse: IntArray, rows: IntArray,
    action: AnyInt, dst_like: AnyInt,
):
    """The edges of the states ``perm`` keeps, in its order: ``(indptr, dst, action, rows)``
    in the new numbering, ``rows[i, j]`` term i's row of edge j (``rows`` and ``action`` are
    the merge's, indexed by the edges of ``indptr``; ``action`` is term 0's column). ``action``
    and ``rows`` keep their dtypes (int32 where the ids fit: at 10⁷ edges a term, 120 MB less
    at the build's peak); ``dst`` takes ``dst_like``'s (int32 where the states fit: backward
    induction, which reads it every sweep, runs 1.75× as fast)."""
    n, m = len(perm), rows.shape[0]
    # in the old order, writing each edge where it goes: reading in order and writing
    # scattered costs less than the other way round
    new_indptr = np.zeros(n + 1, dtype=np.int64)
    for s in range(len(inverse)):
        if inverse[s] >= 0:
            new_indptr[inverse[s] + 1] = indptr[s + 1] - indptr[s]
    for t in range(n):
        new_indptr[t + 1] += new_indptr[t]
    n_edges = new_indptr[n]
    new_dst = np.empty(n_edges, dtype=dst_like.dtype)
    new_action = np.empty(n_edges, dtype=action.dtype)
    new_rows = np.empty((m, n_edges), dtype=rows.dtype)
    for s in range(len(inverse)):
        if inverse[s] < 0:
            continue
        j = new_indptr[inverse[s]]
        for e in range(indptr[s], indptr[s + 1]):
            new_dst[j] = inverse[ldst[e]]
            new_action[j] = action[rows[0, e]]
            for i in range(m):
                new_rows[i, j] = rows[i, e]
            j += 1
    return new_indptr, new_dst, new_action, new_rows
