"""``qstore bench stochastic`` (qstore_lab/bench_stochastic.py) compares what it says it
compares: two models on the same ``(s, a)``, the stochastic one ``b`` distinct successors each,
the deterministic successor among them with its reward; both solvers run the same passes, over
``b``× the outcomes. No times are asserted (the targets live in docs/benchmarks.md)."""

from __future__ import annotations

import numpy as np

from app.core.graph import build_graph
from app.core.graph_stochastic import build_stochastic_graph
from app.solvers.common import Objective
from app.solvers.exact import exact, exact_stochastic
from qstore_lab.bench_stochastic import N_ACTIONS, _terms, bench_stochastic


def test_the_models_share_their_state_actions_and_the_recorded_successor() -> None:
    for b in (1, 3, 8):
        det, sto, goals = _terms(400, b)
        assert len(det) == len(sto) == 2 and len(goals) >= 1
        for d, s in zip(det, sto, strict=True):
            assert s.stochastic and not d.stochastic and len(s) == b * len(d)
            assert (s.src.reshape(-1, b) == d.src[:, None]).all()
            assert (s.action.reshape(-1, b) == d.action[:, None]).all()
            succ = s.dst.reshape(-1, b)
            assert (np.diff(succ, axis=1) > 0).all()  # b distinct successors, sorted
            recorded = succ == d.dst[:, None]
            assert (recorded.sum(axis=1) == 1).all()  # the deterministic one among them
            assert np.array_equal(s.reward.reshape(-1, b)[recorded], d.reward)
            assert (s.visits >= 1).all() and (d.visits == 1).all()
            assert not np.isin(d.src, goals).any()  # goals are absorbing: no out-edges


def test_one_successor_is_the_deterministic_model_under_both_solvers() -> None:
    """At b = 1 the two models are one MDP: the stochastic optimum (no goal required) is at
    least the deterministic one (a path that ends on a goal), and its goal probability is what
    its policy earns, 0 or 1 in a deterministic world."""
    det, sto, goals = _terms(400, 1)
    for horizon in (10, 40):
        objective = Objective((1.0, 0.5), goals, horizon, 0.95)
        path = exact(build_graph(det, N_ACTIONS, 0, goals), objective)
        policy = exact_stochastic(build_stochastic_graph(sto, N_ACTIONS, 0), objective).policy
        assert policy is not None
        assert policy.expected_return >= path.ret - 1e-9
        assert policy.goal_probability in (0.0, 1.0)


def test_each_row_compares_equal_passes_over_b_times_the_outcomes() -> None:
    rows = bench_stochastic(400, successors=(1, 3), horizon=30, repeats=1)
    assert [r["successors"] for r in rows] == [1, 3]
    for row in rows:
        assert row["deterministic_passes"] == row["stochastic_passes"] == 30
        assert row["outcomes"] == row["successors"] * row["state_actions"]
        assert row["target"] == row["successors"]
        assert row["within_target"] == (row["ratio"] <= row["successors"])
    assert rows[0]["states"] == rows[0]["deterministic_states"]  # b = 1: the same graph
    assert rows[0]["outcomes"] == rows[0]["deterministic_edges"]
