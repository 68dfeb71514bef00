"""Solver ccs (app/solvers/fronts/ccs.py): exact's return for every non-negative weight
vector, from a CCS computed once per graph, objective goals, horizon and γ."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from app.core.graph import build_graph
from app.solvers import NoPathError, Objective, SolverLimitError, exact
from app.solvers.fronts.ccs import CACHE, ccs, ccs_many
from tests.solvers.fronts.brute import close, random_front_problem


@pytest.mark.parametrize("dag", [True, False])
@pytest.mark.parametrize("m", [2, 3, 4])
def test_ccs_answers_are_exacts_returns(dag: bool, m: int) -> None:
    rng = np.random.default_rng(300 * m + dag)
    answered = 0
    for _ in range(60):
        p = random_front_problem(rng, m, dag, max_states=8)
        graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
        base = Objective(p.weights, p.goal_array(), p.horizon, p.gamma)
        weights = rng.dirichlet(np.ones(m), size=25) * rng.choice([1.0, 10.0])
        weights[0] = 0.0
        weights[1] = np.eye(m)[0]
        try:
            many = ccs_many(graph, weights, base)
        except NoPathError:
            continue
        for row, got in zip(weights, many, strict=True):
            want = exact(graph, Objective(tuple(row), base.goals, p.horizon, p.gamma))
            assert close(got.ret, want.ret), (got.ret, want.ret)
            assert got.solver == "ccs" and got.reached_goal
            assert got.stats["ccs_cached"] is False  # this batch computed it
        single = ccs(graph, Objective(tuple(weights[2]), base.goals, p.horizon, p.gamma))
        assert close(single.ret, many[2].ret) and single.stats["ccs_cached"] is True
        answered += 1
    assert answered >= 20


def test_cache_is_per_graph_and_objective_and_dies_with_the_graph() -> None:
    rng = np.random.default_rng(9)
    while True:
        p = random_front_problem(rng, 2, True, max_states=8)
        graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
        objective = Objective((1.0, 1.0), p.goal_array(), p.horizon, p.gamma)
        try:
            first = ccs(graph, objective)
            break
        except NoPathError:
            continue
    assert first.stats["ccs_cached"] is False
    assert ccs(graph, objective).stats["ccs_cached"] is True
    other = Objective((1.0, 1.0), p.goal_array(), p.horizon + 1, p.gamma)
    assert ccs(graph, other).stats["ccs_cached"] is False
    before = len(CACHE)
    del graph
    gc.collect()
    assert len(CACHE) == before - 2


def test_negative_weights_are_refused() -> None:
    rng = np.random.default_rng(4)
    p = random_front_problem(rng, 2, True)
    graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
    with pytest.raises(SolverLimitError) as info:
        ccs_many(graph, np.array([[1.0, 0.0], [0.5, -1.0]]),
                 Objective((1.0, 1.0), p.goal_array(), p.horizon, p.gamma))
    assert info.value.limit == "negative_weight" and "weight vector 1" in str(info.value)
