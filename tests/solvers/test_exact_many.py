"""The batch of the exact solver (exact_many): the same answer, path and all, as one exact
solve per weight vector, on random graphs (DAGs and cycles) and trained-size grids."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.graph import build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import full_graph
from app.solvers import NoPathError, Objective, SolverLimitError, SolverOptions, exact
from app.solvers.exact import exact_many
from tests.randgraphs import random_problem


def same(a, b) -> None:
    assert a.edges.tolist() == b.edges.tolist()
    assert a.ret == b.ret and a.term_returns == b.term_returns
    assert a.states.tolist() == b.states.tolist()
    assert a.step_rewards.tolist() == b.step_rewards.tolist()
    assert a.stats["method"] == b.stats["method"]
    assert a.stats["iterations"] == b.stats["iterations"]
    assert a.guarantee == b.guarantee and a.reached_goal == b.reached_goal


def test_batch_equals_one_by_one_on_random_graphs() -> None:
    rng = np.random.default_rng(11)
    solved = 0
    for _ in range(300):
        p = random_problem(rng)
        graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
        objective = Objective(p.weights, p.goal_array(), p.horizon, p.gamma)
        k = int(rng.integers(1, 40))
        weights = rng.choice([-2.0, -1.0, 0.0, 0.5, 1.0, 3.0], size=(k, len(p.weights)))
        weights[0] = p.weights
        try:
            batch = exact_many(graph, weights, objective)
        except NoPathError:
            with pytest.raises(NoPathError):
                exact(graph, objective)
            continue
        assert len(batch) == k
        for row, got in zip(weights, batch, strict=True):
            one = exact(graph, Objective(tuple(row), objective.goals, p.horizon, p.gamma))
            same(got, one)
        solved += 1
    assert solved >= 100


@pytest.mark.parametrize("moves", [2, 4])
def test_batch_equals_one_by_one_on_grids(moves: int) -> None:
    mdp = make_grid(6, moves=moves)
    graph = full_graph(mdp, ["path", "gold", "hazard", "step-cost"])
    objective = Objective((1.0, 1.0, 1.0, 1.0), mdp.goals, mdp.horizon)
    weights = np.random.default_rng(3).uniform(-1, 3, size=(600, 4))  # past one chunk
    batch = exact_many(graph, weights, objective)
    for row, got in zip(weights, batch, strict=True):
        same(got, exact(graph, Objective(tuple(row), mdp.goals, mdp.horizon)))


def test_overflow_names_the_vector_and_the_deadline_holds_between_chunks() -> None:
    mdp = make_grid(4)
    graph = full_graph(mdp, ["path", "gold"])
    objective = Objective((1.0, 1.0), mdp.goals, mdp.horizon)
    weights = np.array([[1.0, 1.0], [1e308, 1e308], [1.0, 0.0]])
    with pytest.raises(SolverLimitError, match="weight vector 1") as info:
        exact_many(graph, weights, objective)
    assert info.value.limit == "overflow"
    with pytest.raises(SolverLimitError) as info:
        exact_many(graph, np.ones((300, 2)), objective, SolverOptions(deadline=0.0))
    assert len(exact_many(graph, np.ones((3, 2)), objective, SolverOptions(deadline=0.0))) == 3
    assert info.value.limit == "solver_timeout"
    with pytest.raises(ValueError):
        exact_many(graph, np.ones((3, 3)), objective)
