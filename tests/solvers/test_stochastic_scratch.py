"""``scratch`` on a stochastic model (app/solvers/scratch.py): Q-learning in the env's
own P (or in P̂ without one), its greedy policy scored on P̂."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.graph_stochastic import build_stochastic_graph
from app.envs.registry import build
from app.envs.true_model import true_edges
from app.rl.expected import optimal, policy_table, policy_value
from app.solvers.common import Objective, SolverOptions
from app.solvers.exact import exact_stochastic
from app.solvers.registry import REGISTRY


def slip_grid_graph(episodes: int):
    built = build("grid", {"size": 5, "moves": 4, "slip": 0.2})
    edges = [replace(e, meta=replace(e.meta, episodes=episodes, seed=7, gamma=0.99,
                                     algorithm="q-learning"))
             for e in true_edges(built, ["path", "step-cost"])]
    m = built.outcomes
    return m, build_stochastic_graph(edges, m.n_actions, m.start)


@pytest.mark.parametrize("with_env", [True, False])
def test_scratch_trains_and_is_scored_on_p_hat(with_env):
    m, graph = slip_grid_graph(2000)
    objective = Objective((1.0, 1.0), m.goals, 30, 1.0)
    options = SolverOptions(env=m if with_env else None, seed=1)
    got = REGISTRY["scratch"].run(graph, objective, options)
    best = exact_stochastic(graph, objective, options)
    assert got.policy is not None and best.policy is not None
    REGISTRY["scratch"].check_stats(got.stats, stochastic=True)
    assert got.stats["simulator"] == ("env" if with_env else "stored-graph")
    assert "scored on P̂" in got.guarantee
    # never above exact's optimum on the same P̂; P̂ here is the env's P, so both are the
    # policies' true values, and a trained Q-learner comes close
    reward = m.composed_reward({"path": 1.0, "step-cost": 1.0})
    true_best = optimal(m, reward, horizon=30).value
    assert best.policy.expected_return == pytest.approx(true_best, abs=1e-9)
    rows = [{"state": s, "steps_left": k, "action": a} for s, k, a in zip(
        got.policy.states.tolist(), got.policy.steps_left.tolist(),
        got.policy.actions.tolist(), strict=True)]
    value = policy_value(m, reward, policy_table(rows, m.n_states, 30), horizon=30)
    assert value == pytest.approx(got.policy.expected_return, abs=1e-9)
    assert value <= true_best + 1e-9
    assert value > true_best - 0.1 * abs(true_best)


def test_scratch_is_seeded():
    m, graph = slip_grid_graph(300)
    objective = Objective((1.0, 1.0), m.goals, 30, 1.0)
    a, b = (REGISTRY["scratch"].run(graph, objective, SolverOptions(env=m)) for _ in range(2))
    assert a.policy is not None and b.policy is not None
    assert np.array_equal(a.policy.actions, b.policy.actions)
