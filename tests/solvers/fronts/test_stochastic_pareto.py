"""``pareto`` on a stochastic model is the front of the deterministic stationary policies, and
exactly that: a policy that chooses by steps left can reach a vector outside it, even one that
dominates a point of it, where a state is reached with different numbers of steps left."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.graph_stochastic import build_stochastic_graph
from app.solvers.common import Objective
from app.solvers.fronts.convex import convex_front
from app.solvers.fronts.stochastic_pareto import stochastic_pareto_front
from tests.stochastic_mdps import Problem, evaluate, kept_model

START, SIDE, FORK, GOAL = 0, 1, 2, 3
AT_FORK = {0: (1.0, 0.0), 1: (0.0, 1.0), 2: (0.4, 0.4)}
"""The fork's three actions, each to the goal with these two terms' rewards."""


def reached_two_ways() -> Problem:
    """From the start, the fork half the time at once, half the time by way of a side state:
    with 4 or with 3 of 5 steps left. A DAG the horizon does not bind."""
    counts = {(START, 0): {SIDE: 1, FORK: 1}, (SIDE, 0): {FORK: 1}}
    counts |= {(FORK, a): {GOAL: 1} for a in AT_FORK}
    rewards = tuple({(START, 0, SIDE): 0.0, (START, 0, FORK): 0.0, (SIDE, 0, FORK): 0.0}
                    | {(FORK, a, GOAL): r[i] for a, r in AT_FORK.items()} for i in range(2))
    return Problem(3, (START, SIDE, FORK, GOAL), (counts, counts), rewards, START, (GOAL,))


def returns(problem: Problem, policy: dict[tuple[int, int], int], horizon: int
            ) -> tuple[float, float]:
    p, _ = kept_model(problem)
    return (evaluate(problem, policy, [1.0, 0.0], 1.0, horizon, p),
            evaluate(problem, policy, [0.0, 1.0], 1.0, horizon, p))


def test_the_front_is_the_stationary_policies_and_a_steps_left_policy_can_dominate_it() -> None:
    problem, horizon = reached_two_ways(), 5
    graph = build_stochastic_graph(problem.model_edges(), 3, START)
    objective = Objective((1.0, 1.0), np.array([GOAL]), horizon, 1.0)
    front = stochastic_pareto_front(graph, objective, None, max_points=10)
    got = np.array(sorted(p.returns for p in front.points))
    np.testing.assert_allclose(got, sorted(AT_FORK.values()), atol=1e-12)  # one per action
    assert "deterministic stationary policies" in front.guarantee
    assert "steps left" in front.guarantee and "not the front over every policy" in \
        front.guarantee
    # the fork's action by steps left: the first action when reached at once, the second by
    # way of the side state: (1/2, 1/2), which dominates the stationary point (0.4, 0.4)
    both = {(START, 5): 0, (SIDE, 4): 0, (FORK, 4): 0, (FORK, 3): 1}
    mixed = returns(problem, both, horizon)
    assert mixed == pytest.approx((0.5, 0.5))
    assert all(m > r for m, r in zip(mixed, AT_FORK[2], strict=True))
    # convex is exact over every policy for linear preferences: no policy beats a point's
    # weighted value at its weight, the steps-left one included
    for point in convex_front(graph, objective, None, max_points=10, max_calls=100).points:
        assert point.weight is not None
        best = float(np.dot(point.weight, point.returns))
        assert float(np.dot(point.weight, mixed)) <= best + 1e-12
