"""Evaluation helpers (app/rl/evaluate.py): rollouts, path returns, the full graph."""

from __future__ import annotations

import numpy as np
import pytest

from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import full_graph, greedy_rollout, path_return, true_optimum

PATH_GOLD = {"path": 1.0, "gold": 1.0}


def optimal_q(mdp, reward, gamma: float) -> np.ndarray:
    """Q* of a right/down grid by one backward sweep (states are in topological order)."""
    q = np.full((mdp.n_states, mdp.n_actions), -np.inf)
    for s in reversed(range(mdp.n_states)):
        for a in range(mdp.n_actions):
            d = int(mdp.next_state[s, a])
            if d < 0:
                continue
            nxt = 0.0 if mdp.is_goal(d) else q[d].max()
            q[s, a] = reward[s, a] + gamma * nxt
    return q


@pytest.mark.parametrize("size", [3, 6, 10])
def test_greedy_rollout_of_optimal_q_is_optimal(size: int) -> None:
    g = make_grid(size)
    q = optimal_q(g, g.composed_reward(PATH_GOLD), 1.0)
    roll = greedy_rollout(g, q)
    assert roll.reached_goal
    assert len(roll.actions) == 2 * size - 2 == len(roll.states) - 1
    assert path_return(g, roll.states, roll.actions, PATH_GOLD) == 3 * size + 195


def test_greedy_rollout_ties_to_lowest_action_and_stops_at_horizon() -> None:
    g = make_grid(4, moves=4, horizon=5)
    roll = greedy_rollout(g, np.zeros((g.n_states, g.n_actions)))
    # all ties: always "right" until the wall, then "down" (left is lower than up)
    assert roll.actions[:3] == [0, 0, 0]
    assert len(roll.actions) == 5 and not roll.reached_goal
    # an unavailable action is never taken, even with the highest Q
    q = np.zeros((g.n_states, g.n_actions))
    q[:, 3] = 10.0  # up
    roll = greedy_rollout(g, q)
    assert roll.actions[0] != 3
    assert greedy_rollout(g, q, start=int(g.goals[0])).states == [int(g.goals[0])]


def test_path_return_checks_transitions_and_discounts() -> None:
    g = make_grid(3)
    states, actions = [0, 1, 4], [0, 1]  # right, down onto the gold at (1, 1)
    assert path_return(g, states, actions, PATH_GOLD) == 2.0 + 1.0
    assert path_return(g, states, actions, PATH_GOLD, gamma=0.5) == 1.0 + 0.5 * 2.0
    assert path_return(g, states, actions, {"path": 2.0, "step-cost": 1.0}) == 2.0
    with pytest.raises(ValueError):
        path_return(g, [0, 3, 4], [0, 1], PATH_GOLD)  # right from 0 leads to 1, not 3
    assert path_return(g, [0], [], PATH_GOLD) == 0.0
    # an unavailable action is no transition, even to the "state" -1 it is marked with
    g4 = make_grid(3, moves=4)
    with pytest.raises(ValueError):
        path_return(g4, [0, -1], [2], PATH_GOLD)  # left from (0, 0)
    with pytest.raises(ValueError):
        path_return(g4, [1, 0], [-2], PATH_GOLD)  # -2 is not "left"
    with pytest.raises(ValueError):
        path_return(g, [0, 1], [0, 1], PATH_GOLD)  # more actions than steps
    with pytest.raises(ValueError):
        path_return(g, [0, 1, 4, 5], [0, 1], PATH_GOLD)  # more states than steps


@pytest.mark.parametrize("moves", [2, 4])
def test_full_graph_holds_every_transition_with_true_rewards(moves: int) -> None:
    g = make_grid(4, moves=moves)
    graph = full_graph(g, ["path", "gold", "hazard"])
    # every transition, less those from states (0, 0) never reaches (with four moves: a gold
    # cell without its bit set)
    assert graph.n_edges + graph.stats.unreachable == int(g.valid.sum())
    assert graph.stats.unreachable == (0 if moves == 2 else 16)  # 2 golds × 2 masks × 4 moves
    assert graph.n_terms == 3
    src = graph.states[np.searchsorted(graph.indptr, np.arange(graph.n_edges), side="right") - 1]
    dst = graph.states[graph.dst]
    assert np.array_equal(g.next_state[src, graph.action], dst)
    for i, task in enumerate(["path", "gold", "hazard"]):
        assert np.array_equal(graph.reward[i], g.rewards[task][src, graph.action])


def test_true_optimum_with_discount_matches_discounted_q() -> None:
    g = make_grid(6)
    weights = {"path": 1.0, "gold": 3.0, "hazard": 1.0}
    for gamma in (0.0, 0.5, 0.95, 1.0):
        sol = true_optimum(g, weights, gamma=gamma)
        q = optimal_q(g, g.composed_reward(weights), gamma)
        assert sol.ret == pytest.approx(q[0].max(), abs=1e-9)
        assert path_return(g, sol.states.tolist(), sol.actions.tolist(), weights, gamma) == (
            pytest.approx(sol.ret, abs=1e-9)
        )
