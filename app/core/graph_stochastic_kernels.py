"""The compiled passes of :func:`app.core.graph_stochastic.build_stochastic_graph`.

Like :mod:`app.core.graph_kernels` (whose local-id, reachability and height passes the stochastic
build reuses), every kernel is linear in the rows it reads and releases the GIL. The inputs are
each term's rows sorted by ``(src, action, dst)``, as a stochastic snapshot and the edge
table's primary key hold them.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.graph_kernels import least_head

AnyInt = NDArray[np.integer]
IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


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

    Returns ``(rows, flat, lengths, n_union)`` over the ``(src, action)`` every term recorded
    (keys ascending), each with the union of the terms' successors (ascending): ``lengths[j]``
    is the j-th one's number of successors, ``rows[i, o]`` term i's row (within the term) of
    outcome ``o`` or -1 where term i did not see that successor, ``flat[o]`` the flat index of
    a row holding outcome ``o`` (for its keys); ``n_union`` counts the distinct
    ``(src, action)`` any term recorded.
    """
    m = len(offsets) - 1
    pos = offsets[:-1].copy()
    end = offsets[1:]
    total = end[-1] - offsets[0]
    rows = np.full((m, total), -1, dtype=np.int64)
    flat = np.empty(total, dtype=np.int64)
    lengths = np.empty(total, dtype=np.int64)
    gpos = np.empty(m, dtype=np.int64)
    gend = np.empty(m, dtype=np.int64)
    n_common = 0
    n_out = 0
    n_union = 0
    while True:
        best = least_head(src, action, pos, end)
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
            gpos[i], gend[i] = p, q
            present += q > p
            pos[i] = q
        if present < m:
            continue
        first = n_out
        while True:  # an m-way merge of the group's successors
            low = -1
            for i in range(m):
                if gpos[i] < gend[i] and (low < 0 or dst[gpos[i]] < dst[gpos[low]]):
                    low = i
            if low < 0:
                break
            d = dst[gpos[low]]
            flat[n_out] = gpos[low]
            for i in range(m):
                if gpos[i] < gend[i] and dst[gpos[i]] == d:
                    rows[i, n_out] = gpos[i] - offsets[i]
                    gpos[i] += 1
            n_out += 1
        lengths[n_common] = n_out - first
        n_common += 1
    return rows[:, :n_out], flat[:n_out], lengths[:n_common], n_union


@njit(nogil=True, cache=True)
def term_means(rows: IntArray, order: IntArray, kept: IntArray, outptr: IntArray,
               visits: IntArray, reward: FloatArray, q: FloatArray, count: IntArray,
               pooled: bool) -> tuple[bool, FloatArray, FloatArray]:
    """One term's visit-weighted means over the kept outcomes it saw, per choice: ``(every
    choice has a count ≥ 1, R̂_i, its q)``. ``rows[kept[o]]`` is the term's row of outcome
    ``o`` (``-1``: not seen), in its own order through ``order`` (empty: sorted already);
    ``pooled``: its counts are added into ``count`` (per outcome). One pass, where numpy
    would make a temporary per step."""
    n_choices = len(outptr) - 1
    mean_r = np.empty(n_choices)
    mean_q = np.empty(n_choices)
    sort = len(order) > 0
    for c in range(n_choices):
        total = 0
        r_sum = 0.0
        q_sum = 0.0
        for o in range(outptr[c], outptr[c + 1]):
            r = rows[kept[o]]
            if r < 0:
                continue  # a successor this term did not see weighs 0 in its own means
            if sort:
                r = order[r]
            n = visits[r]
            total += n
            r_sum += n * reward[r]
            q_sum += n * q[r]
            if pooled:
                count[o] += n
        if total < 1:
            return False, mean_r, mean_q
        mean_r[c] = r_sum / total
        mean_q[c] = q_sum / total
    return True, mean_r, mean_q


@njit(nogil=True, cache=True)
def probabilities(count: IntArray, outptr: IntArray) -> tuple[IntArray, FloatArray]:
    """``(n(s, a), P̂(s' | s, a) = n(s, a, s') / n(s, a))`` from the pooled counts."""
    n_choices = len(outptr) - 1
    visits = np.zeros(n_choices, dtype=np.int64)
    prob = np.empty(len(count))
    for c in range(n_choices):
        total = 0
        for o in range(outptr[c], outptr[c + 1]):
            total += count[o]
        visits[c] = total
        for o in range(outptr[c], outptr[c + 1]):
            prob[o] = count[o] / total
    return visits, prob
