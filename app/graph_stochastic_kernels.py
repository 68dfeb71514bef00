"""The compiled passes of :func:`app.graph_stochastic.build_stochastic_graph`.

Like :mod:`app.graph_kernels` (whose local-id, reachability and height passes the stochastic
build reuses), every kernel is linear in the rows it reads and releases the GIL. The inputs are
each term's rows sorted by ``(src, action, dst)``, as a stochastic snapshot and the edge
table's primary key hold them.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

AnyInt = NDArray[np.integer]


@njit(nogil=True, cache=True)
def sorted_unique_outcomes(src: AnyInt, action: AnyInt, dst: AnyInt) -> bool:
    """Whether ``(src, action, dst)`` is strictly increasing: sorted, no outcome twice."""
    for i in range(1, len(src)):
        if src[i] != src[i - 1]:
            if src[i] < src[i - 1]:
                return False
        elif action[i] != action[i - 1]:
            if action[i] < action[i - 1]:
                return False
        elif dst[i] <= dst[i - 1]:
            return False
    return True


@njit(nogil=True, cache=True)
def merge_outcomes(src: AnyInt, action: AnyInt, dst: AnyInt, offsets: AnyInt):  # type: ignore[no-untyped-def]
    """An m-way merge of the terms' ``(src, action)`` groups; term i's rows are
    ``offsets[i]:offsets[i+1]`` of the flat arrays, sorted by ``(src, action, dst)``.

    Returns ``(starts, lengths, n_union, mismatched)``: ``starts[i, j]`` is term i's first row
    (within the term) of the j-th ``(src, action)`` every term recorded with the same successor
    set, ``lengths[j]`` its number of successors, keys ascending; ``n_union`` counts the
    distinct ``(src, action)`` any term recorded, ``mismatched`` those every term recorded but
    with differing successor sets.
    """
    m = len(offsets) - 1
    pos = offsets[:-1].copy()
    end = offsets[1:]
    shortest = end[0] - pos[0]
    for i in range(1, m):
        shortest = min(shortest, end[i] - pos[i])
    starts = np.empty((m, shortest), dtype=np.int64)
    lengths = np.empty(shortest, dtype=np.int64)
    gstart = np.empty(m, dtype=np.int64)
    glen = np.empty(m, dtype=np.int64)
    n_common = 0
    n_union = 0
    mismatched = 0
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
        for i in range(m):
            p = pos[i]
            q = p
            while q < end[i] and src[q] == bs and action[q] == ba:
                q += 1
            gstart[i], glen[i] = p, q - p
            present += q > p
            pos[i] = q
        if present < m:
            continue
        same = True
        for i in range(1, m):
            if glen[i] != glen[0]:
                same = False
                break
            for k in range(glen[0]):
                if dst[gstart[i] + k] != dst[gstart[0] + k]:
                    same = False
                    break
            if not same:
                break
        if not same:
            mismatched += 1
            continue
        for i in range(m):
            starts[i, n_common] = gstart[i] - offsets[i]
        lengths[n_common] = glen[0]
        n_common += 1
    return starts[:, :n_common], lengths[:n_common], n_union, mismatched


@njit(nogil=True, cache=True)
def outcome_rows(starts: AnyInt, lengths: AnyInt) -> NDArray[np.int64]:
    """``[m, O]``: each term's row (within the term) of every outcome, choice after choice."""
    m, c = starts.shape
    total = 0
    for j in range(c):
        total += lengths[j]
    rows = np.empty((m, total), dtype=np.int64)
    o = 0
    for j in range(c):
        for k in range(lengths[j]):
            for i in range(m):
                rows[i, o] = starts[i, j] + k
            o += 1
    return rows
