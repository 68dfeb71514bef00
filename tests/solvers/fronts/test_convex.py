"""The convex coverage set by OLS (app/solvers/fronts/convex.py) against brute force: every path
enumerated, the CCS by one LP per distinct return vector; DAGs and cycles, 2–4 objectives."""

from __future__ import annotations

import numpy as np
import pytest

from app.solvers import NoPathError, SolverLimitError
from app.solvers.fronts.convex import (
    SAME_WEIGHT,
    _near_any,
    _unique_rows,
    convex_front,
    corner_weights,
)
from tests.randgraphs import all_paths, graph_and_objective
from tests.solvers.fronts.brute import (
    check_paths,
    close,
    convex_subset,
    random_front_problem,
    same_sets,
)


@pytest.mark.parametrize("dag", [True, False])
@pytest.mark.parametrize("m", [2, 3, 4])
def test_convex_equals_brute_force(dag: bool, m: int) -> None:
    rng = np.random.default_rng(2000 * m + dag)
    several = nontrivial = 0
    for _ in range(120):
        p = random_front_problem(rng, m, dag, max_states=9)
        graph, objective = graph_and_objective(p)
        paths = all_paths(p)
        if not paths:
            with pytest.raises(NoPathError):
                convex_front(graph, objective, None, max_points=10**6, max_calls=10**6)
            continue
        front = convex_front(graph, objective, None, max_points=10**6, max_calls=10**6)
        vectors = [r for _, r in paths]
        expected = convex_subset(vectors)
        got = [pt.returns for pt in front.points]
        assert same_sets(got, expected), (got, expected)
        check_paths(p, graph, front)
        # each point is optimal at its weight, over every path
        for pt in front.points:
            w = np.asarray(pt.weight)
            assert np.all(w >= 0) and abs(w.sum() - 1) < 1e-9
            best = max(float(w @ np.asarray(v)) for v in vectors)
            assert close(float(w @ np.asarray(pt.returns)), best)
        assert front.stats["oracle_calls"] >= len(front.points)
        several += len(expected) >= 2
        nontrivial += len(expected) > 2
    assert several >= 10 and nontrivial >= 3


def test_corner_weights_in_two_dimensions() -> None:
    # u(w) = max(w·(3,0), w·(2,2), w·(0,3)): corners where (3,0)~(2,2) and (2,2)~(0,3)
    corners = corner_weights(np.array([[3.0, 0.0], [2.0, 2.0], [0.0, 3.0]]))
    got = corners[np.argsort(corners[:, 0])]
    assert np.allclose(got, [(0.0, 1.0), (1 / 3, 2 / 3), (2 / 3, 1 / 3), (1.0, 0.0)],
                       rtol=0, atol=1e-12)


def test_too_many_oracle_calls_is_a_422_limit() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = random_front_problem(rng, 3, True)
        graph, objective = graph_and_objective(p)
        expected = convex_subset([r for _, r in all_paths(p)]) if all_paths(p) else []
        if len(expected) >= 3:
            break
    with pytest.raises(SolverLimitError) as info:
        convex_front(graph, objective, None, max_points=10**6, max_calls=3)
    assert info.value.limit == "max_oracle_calls"
    with pytest.raises(SolverLimitError) as info:
        convex_front(graph, objective, None, max_points=len(expected) - 1, max_calls=10**6)
    assert info.value.limit == "max_points"


def test_corner_dedup_equals_pairwise_comparison() -> None:
    # corners on the simplex's faces share coordinates (zeros), near-duplicates come within
    # 1e-9, chains of them too: the sorted kernels keep and match what comparing every pair does
    rng = np.random.default_rng(7)
    for _ in range(30):
        base = rng.dirichlet(np.ones(5), size=40)
        base[rng.random(base.shape) < 0.3] = 0.0
        rows = np.vstack([base, base[rng.integers(0, 40, 30)]
                          + rng.choice([0.0, 4e-10, 9e-10, 1.5e-9, 2e-9], size=(30, 5))])
        rows = rows[rng.permutation(len(rows))]
        kept: list[np.ndarray] = []
        for row in rows:
            if not any(np.all(np.abs(row - k) <= SAME_WEIGHT) for k in kept):
                kept.append(row)
        assert np.array_equal(_unique_rows(rows), np.array(kept))
        ref = rows[:25]
        near = [bool(np.any(np.all(np.abs(ref - row) <= SAME_WEIGHT, axis=1))) for row in rows]
        assert _near_any(rows, ref, SAME_WEIGHT).tolist() == near
