"""The linear-time build (app/core/graph.py, app/core/graph_kernels.py) against the build it
replaced (tests/reference_graph.py): the same graph, array for array, on random graphs with cycles,
conflicting destinations, left-out and unreachable edges, sorted or shuffled terms, dense or
sparse state ids."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core import graph_kernels as gk
from app.core.graph import Graph, ModelEdges, build_graph
from tests.randgraphs import Problem, problems
from tests.reference_graph import reference_build_graph

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_same_graph(got: Graph, want: Graph) -> None:
    for name in ("states", "indptr", "action", "dst", "reward", "q", "visits"):
        a, b = getattr(got, name), getattr(want, name)
        # the build keeps actions, destinations and visits int32 where they fit (the
        # reference: int64)
        narrowed = name in ("action", "dst", "visits") and a.dtype == np.int32
        assert a.dtype == b.dtype or narrowed, name
        assert np.array_equal(a, b, equal_nan=True), name
    assert got.start == want.start
    assert (got.levels is None) == (want.levels is None)
    if want.levels is not None:
        assert got.levels is not None and np.array_equal(got.levels, want.levels)
    assert got.max_depth == want.max_depth
    assert got.stats == want.stats
    assert got.meta == want.meta
    assert got.n_actions == want.n_actions


def _terms(p: Problem, data: st.DataObject, *, scale: int, shuffled: bool) -> list[ModelEdges]:
    """The problem's terms with random q and visits, some destinations of later terms moved
    (conflicts), relabelled by ``scale`` (sparse ids), sorted by key unless ``shuffled``; ids
    in the smallest integer dtypes (as a snapshot stores them) for some terms."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    terms = []
    for i, t in enumerate(p.model_edges(gamma=data.draw(st.sampled_from([0.0, 0.5, 1.0])))):
        n = len(t)
        dst = t.dst.copy()
        if i > 0 and n and rng.random() < 0.5:
            flip = rng.random(n) < 0.3
            dst[flip] += 1  # labels are < 41, so +1 may hit another state or none
        order = rng.permutation(n) if shuffled else np.lexsort((t.action, t.src))
        reward = t.reward.copy()
        if rng.random() < 0.2 and n and scale < 1000:
            # recovered from q for this term (recovery allocates by the largest id)
            reward[rng.random(n) < 0.5] = np.nan
        ids = np.int16 if scale < 1000 and rng.random() < 0.5 else np.int64
        terms.append(ModelEdges(
            src=(t.src[order] * scale).astype(ids), action=t.action[order].astype(
                np.int8 if ids == np.int16 else np.int64),
            dst=(dst[order] * scale).astype(ids), q=rng.normal(size=n)[order],
            reward=reward[order], visits=rng.integers(0, 2**40, size=n)[order], gamma=t.gamma,
        ))
    return terms


@FAST
@given(problems(), st.data(), st.sampled_from([1, 3, 10**12 + 7]), st.booleans())
def test_the_linear_build_is_the_reference_build(
    p: Problem, data: st.DataObject, scale: int, shuffled: bool
) -> None:
    terms = _terms(p, data, scale=scale, shuffled=shuffled)
    goals = np.array(sorted(g * scale for g in p.goals), dtype=np.int64)
    start = p.start * scale
    # the reference build keys edges by src·|A| + action, which only int64 ids can hold
    wide = [replace(t, src=t.src.astype(np.int64), action=t.action.astype(np.int64),
                    dst=t.dst.astype(np.int64)) for t in terms]
    assert_same_graph(build_graph(terms, p.n_actions, start, goals),
                      reference_build_graph(wide, p.n_actions, start, goals))


@pytest.mark.parametrize("shape", ["dag", "cycles"])
def test_a_large_grid_is_the_reference_build(shape: str) -> None:
    """A 60×60 grid (right/down, or four moves with cycles), two terms recording 90% of the
    edges each, one with some destinations moved: both numbering paths agree at size."""
    rng = np.random.default_rng(7)
    w = 60
    cells = np.arange(w * w)
    moves = [(0, 1), (1, 0)] if shape == "dag" else [(0, 1), (1, 0), (0, -1), (-1, 0)]
    src, action, dst = [], [], []
    for a, (dr, dc) in enumerate(moves):
        r, c = cells // w + dr, cells % w + dc
        ok = (r >= 0) & (r < w) & (c >= 0) & (c < w)
        src.append(cells[ok])
        action.append(np.full(ok.sum(), a))
        dst.append((r * w + c)[ok])
    s, a, d = (np.concatenate(x).astype(np.int64) for x in (src, action, dst))
    order = np.lexsort((a, s))
    s, a, d = s[order], a[order], d[order]
    terms = []
    for i in range(2):
        keep = rng.random(len(s)) < 0.9
        dd = d[keep].copy()
        if i:
            dd[rng.random(len(dd)) < 0.01] = 0
        terms.append(ModelEdges(s[keep], a[keep], dd, rng.normal(size=keep.sum()),
                                rng.normal(size=keep.sum()), np.ones(keep.sum(), np.int64),
                                0.9))
    goals = np.array([w * w - 1])
    got = build_graph(terms, len(moves), 0, goals)
    assert_same_graph(got, reference_build_graph(terms, len(moves), 0, goals))
    assert got.is_dag == (shape == "dag")
    assert got.stats.conflicts > 0 and got.stats.left_out > 0


def test_a_term_with_a_key_twice_is_refused() -> None:
    one = np.array([0, 0])
    twice = ModelEdges(one, one, np.array([1, 1]), np.zeros(2), np.zeros(2), one, 0.9)
    with pytest.raises(ValueError, match="twice"):
        build_graph([twice], 1, 0, np.array([1]))


def test_the_sweeps_find_the_levels_the_depth_first_pass_finds() -> None:
    """Where every reached edge goes up, two sweeps give the depth-first pass's heights (and
    unreached states stay −1); one edge down, and they leave it to the depth-first pass."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(2, 40))
        src = np.sort(rng.integers(0, n - 1, int(rng.integers(1, 3 * n))))
        dst = np.minimum(src + 1 + rng.integers(0, 6, len(src)), n - 1)
        indptr = gk.csr_indptr(src, n)
        start = int(rng.integers(0, n))
        height, ok = gk.forward_heights(indptr, dst, start)
        assert ok
        want, acyclic = gk.reached_heights(indptr, dst, start)
        assert acyclic and np.array_equal(height, want)
    def sweeps(src: list[int], dst: list[int], n: int) -> tuple[list[int], bool]:
        height, ok = gk.forward_heights(gk.csr_indptr(np.array(src), n), np.array(dst), 0)
        return height.tolist(), ok

    assert sweeps([0, 1], [1, 0], 2) == ([], False)  # a reached edge down: a cycle here
    assert sweeps([0, 1], [1, 1], 2) == ([], False)  # to itself
    assert sweeps([0, 1], [2, 0], 3) == ([1, -1, 0], True)  # down, but not reached
