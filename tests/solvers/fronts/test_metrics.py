"""Front metrics (app/solvers/fronts/metrics.py): hypervolume by pymoo, EUM over the weights
morl-baselines uses, sparsity as PGMORL defines it — checked against values worked by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.solvers.fronts.metrics import WEIGHTS_FILE, eum, eum_weights, front_metrics, sparsity

pymoo = pytest.importorskip("pymoo", reason="the extra 'fronts' (pymoo) is not installed")


def test_hypervolume_of_a_staircase() -> None:
    points = np.array([[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]])
    m = front_metrics(points, ref_point=np.array([0.0, 0.0]))
    # the union of [0,1]×[0,3], [0,2]×[0,2], [0,3]×[0,1]: 3 + 2·2 − 2 + 3 − 2 = 6
    assert m.hypervolume == pytest.approx(6.0)
    assert m.ref_point == (0.0, 0.0)
    default = front_metrics(points)
    assert default.ref_point == (0.0, 0.0)  # one below the worst of each objective
    assert default.note is None


def test_eum_is_the_mean_of_the_best_scalarised_value() -> None:
    points = np.array([[1.0, 0.0], [0.0, 1.0]])
    w = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    assert eum(points, w) == pytest.approx((1 + 0.5 + 1) / 3)
    shipped = eum_weights(2)
    assert shipped is not None and shipped.shape == (50, 2)
    assert np.allclose(shipped.sum(axis=1), 1.0) and (shipped >= 0).all()
    assert eum_weights(9) is None
    assert front_metrics(points).eum == pytest.approx(eum(points, shipped))


def test_sparsity_as_pgmorl() -> None:
    points = np.array([[0.0, 3.0], [1.0, 1.0], [3.0, 0.0]])
    # sorted gaps: objective 0: 1, 2; objective 1: 1, 2 → (1 + 4 + 1 + 4) / 2
    assert sparsity(points) == pytest.approx(5.0)
    assert sparsity(points[:1]) == 0.0


def test_shipped_weights_are_pymoos() -> None:
    from pymoo.util.ref_dirs import get_reference_directions

    data = json.loads(WEIGHTS_FILE.read_text())
    assert data["n"] == 50 and data["seed"] == 42
    ours = eum_weights(2)
    theirs = get_reference_directions("energy", 2, 50, seed=42)
    assert np.allclose(ours, theirs)
