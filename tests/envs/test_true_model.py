"""An env's known model as stochastic edges with exact integer counts (app/envs/true_model.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.mdp import StochasticMDP
from app.envs.registry import build
from app.envs.true_model import integer_counts, true_edges


def _ratios_are_the_model(mdp: StochasticMDP, counts: np.ndarray) -> None:
    totals = np.bincount(mdp.outcome_sa, weights=counts, minlength=len(mdp.sa_ptr) - 1)
    # the model's floats up to their own rounding (0.9 is 1 − 0.05 − 0.05 there)
    assert np.allclose(counts / totals[mdp.outcome_sa], mdp.prob, rtol=0.0, atol=1e-15)


def test_a_slip_grid_in_tenths_and_twentieths():
    built = build("grid", {"size": 5, "moves": 4, "slip": 0.1})
    counts = integer_counts(built.outcomes)
    assert counts.dtype == np.int64 and set(counts.tolist()) <= {1, 2, 18, 19}
    _ratios_are_the_model(built.outcomes, counts)
    edges = true_edges(built, ["path", "gold"])
    assert [e.meta.component for e in edges] == ["path", "gold"] and edges[0].stochastic
    keys = edges[0].src * 10**6 + edges[0].action * 10**3 + edges[0].dst
    assert (np.diff(keys) > 0).all()  # sorted by (src, action, dst), each once
    with pytest.raises(KeyError, match="no reward 'treasure'"):
        true_edges(built, ["treasure"])


def test_frozen_lake_on_ice_in_thirds():
    pytest.importorskip("gymnasium")
    built = build("gymnasium", {"id": "FrozenLake-v1"})
    counts = integer_counts(built.outcomes)
    assert set(counts.tolist()) <= {1, 2, 3}  # 1/3 each, 2/3 where two slips meet a wall
    _ratios_are_the_model(built.outcomes, counts)


def test_a_probability_with_no_exact_count_is_refused():
    p = 1 / np.pi
    m = StochasticMDP(name="pi", kind="test", sa_ptr=np.array([0, 2, 2, 2]),
                      dst=np.array([1, 2]), prob=np.array([p, 1 - p]),
                      rewards={"r": np.zeros(2)}, start=0, goals=np.array([1, 2]),
                      horizon=2, action_names=("a",))
    with pytest.raises(ValueError, match="no ratios of integers up to 100"):
        integer_counts(m, max_denominator=100)
