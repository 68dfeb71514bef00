"""Tabular Q-learning and SARSA (app/rl/agents.py): seeding, the update rules, convergence."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.core.mdp import TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.rl import agents as agents_module
from app.rl.agents import Algorithm, TabularConfig, train_tabular
from app.rl.evaluate import greedy_rollout, path_return, train_from_scratch, true_optimum
from app.rl.recorder import EdgeRecorder

PATH_GOLD = {"path": 1.0, "gold": 1.0}


def chain_mdp(horizon: int = 10) -> TabularMDP:
    """0 --(only action)--> 1 --a: 10 / b: 0--> 2 (goal); 0 pays 1 on the way."""
    return TabularMDP(
        name="chain",
        kind="test",
        next_state=np.array([[1, -1], [2, 2], [-1, -1]], dtype=np.int64),
        rewards={"t": np.array([[1.0, 0.0], [10.0, 0.0], [0.0, 0.0]])},
        start=0,
        goals=np.array([2], dtype=np.int64),
        horizon=horizon,
        action_names=("a", "b"),
    )


ALWAYS_RANDOM: dict[str, Any] = {"epsilon_start": 1.0, "epsilon_decay": 1.0, "epsilon_min": 1.0}


@pytest.mark.parametrize("algorithm", ["q-learning", "sarsa"])
@pytest.mark.parametrize("moves", [2, 4])
def test_same_seed_same_q_different_seed_different_q(algorithm, moves) -> None:
    g = make_grid(4, moves=moves)
    reward = g.composed_reward(PATH_GOLD)
    cfg = TabularConfig(algorithm=algorithm, episodes=150, seed=11)
    q1 = train_tabular(g, reward, cfg)
    q2 = train_tabular(g, reward, cfg)
    assert np.array_equal(q1, q2)
    q3 = train_tabular(g, reward, TabularConfig(algorithm=algorithm, episodes=150, seed=12))
    assert not np.array_equal(q1, q3)
    assert q1.shape == (g.n_states, g.n_actions)


def test_same_seed_same_recorded_edges() -> None:
    g = make_grid(5)
    reward = g.rewards["gold"]
    cfg = TabularConfig(episodes=100, seed=3)
    r1, r2 = EdgeRecorder(g.n_states, g.n_actions), EdgeRecorder(g.n_states, g.n_actions)
    train_tabular(g, reward, cfg, recorder=r1)
    train_tabular(g, reward, cfg, recorder=r2)
    assert np.array_equal(r1.visits, r2.visits)
    assert np.array_equal(r1.dst, r2.dst)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_q_learning_reaches_the_optimum_on_4x4(seed: int) -> None:
    """With enough exploration Q-learning's greedy path is optimal: 3W + 195 at W = 4.

    (The paper's 1000 episodes with ε decaying by 0.99 reach it for about half the seeds:
    ε is at its floor after ~460 episodes and some branches stay under-valued.)
    """
    g = make_grid(4)
    cfg = TabularConfig(algorithm="q-learning", episodes=2000, epsilon_decay=0.998, seed=seed)
    q = train_tabular(g, g.composed_reward(PATH_GOLD), cfg)
    roll = greedy_rollout(g, q)
    assert roll.reached_goal
    assert path_return(g, roll.states, roll.actions, PATH_GOLD) == 3 * 4 + 195
    assert true_optimum(g, PATH_GOLD).ret == 3 * 4 + 195


def test_q_learning_converges_to_bellman_optimal_q_on_a_chain() -> None:
    g = chain_mdp()
    cfg = TabularConfig(alpha=0.5, gamma=0.9, episodes=300, seed=0, **ALWAYS_RANDOM)
    q = train_tabular(g, g.rewards["t"], cfg)
    assert q[1, 0] == pytest.approx(10.0)
    assert q[1, 1] == pytest.approx(0.0)
    assert q[0, 0] == pytest.approx(1.0 + 0.9 * 10.0)
    assert q[0, 1] == 0.0 and q[2].tolist() == [0.0, 0.0]  # never taken


def _replay_updates(algorithm: Algorithm):
    """Train on the chain one episode at a time and check each update against Eq. 1 / Eq. 2.

    From state 0 the only action is taken; at state 1 the action b is random (ε = 1) and we
    read it off the recorder's visit counts. The update of (0, 0) happens before the update
    of (1, b), so it uses Q(1, ·) as it was at the start of the episode.
    """
    g = chain_mdp()
    alpha, gamma = 0.5, 0.9
    rec = EdgeRecorder(g.n_states, g.n_actions)
    snapshots: list[tuple[np.ndarray, np.ndarray]] = []

    def on_episode(_i, _ret, q):
        snapshots.append((q.copy(), rec.visits.copy()))

    cfg = TabularConfig(algorithm=algorithm, alpha=alpha, gamma=gamma, episodes=40, seed=5,
                        **ALWAYS_RANDOM)
    train_tabular(g, g.rewards["t"], cfg, recorder=rec, on_episode=on_episode)
    prev_q, prev_v = np.zeros((3, 2)), np.zeros((3, 2), dtype=np.int64)
    chosen = []
    for q, v in snapshots:
        (b,) = np.flatnonzero(v[1] - prev_v[1])
        chosen.append(int(b))
        bootstrap = prev_q[1].max() if algorithm == "q-learning" else prev_q[1, b]
        expected_00 = prev_q[0, 0] + alpha * (1.0 + gamma * bootstrap - prev_q[0, 0])
        expected_1b = prev_q[1, b] + alpha * (g.rewards["t"][1, b] - prev_q[1, b])  # goal: no
        assert q[0, 0] == pytest.approx(expected_00, abs=1e-12)  # bootstrap past it
        assert q[1, b] == pytest.approx(expected_1b, abs=1e-12)
        assert q[1, 1 - b] == prev_q[1, 1 - b]
        prev_q, prev_v = q, v
    return prev_q, chosen


def test_q_learning_update_is_eq_1() -> None:
    _, chosen = _replay_updates("q-learning")
    assert set(chosen) == {0, 1}  # both branches explored: the test saw both cases


def test_sarsa_update_is_eq_2_and_differs_from_q_learning() -> None:
    q_sarsa, chosen = _replay_updates("sarsa")
    q_ql, chosen_ql = _replay_updates("q-learning")
    assert set(chosen) == {0, 1}
    # the same seed makes the same random choices; only the bootstrap differs
    assert chosen == chosen_ql
    assert q_sarsa[1].tolist() == pytest.approx(q_ql[1].tolist())
    assert q_sarsa[0, 0] < q_ql[0, 0]  # on-policy: it pays for the random branch


def test_sarsa_on_grid_runs_and_differs_from_q_learning() -> None:
    g = make_grid(5)
    reward = g.composed_reward(PATH_GOLD)
    q_sarsa = train_tabular(g, reward, TabularConfig(algorithm="sarsa", episodes=300, seed=1))
    q_ql = train_tabular(g, reward, TabularConfig(algorithm="q-learning", episodes=300, seed=1))
    assert np.isfinite(q_sarsa).all()
    assert not np.array_equal(q_sarsa, q_ql)
    roll = greedy_rollout(g, q_sarsa)
    assert roll.reached_goal


def test_truncation_bootstraps_termination_does_not() -> None:
    """With horizon 2, state 1 is only ever left on an episode's last, truncated step: its
    update must still bootstrap (truncated is not terminated), so Q(1, loop) exceeds its
    one-step reward of 1. Exiting to the goal terminates: Q(·, exit) is its reward, 0."""
    g = TabularMDP(
        name="loop",
        kind="test",
        next_state=np.array([[1, 2], [0, 2], [-1, -1]], dtype=np.int64),
        rewards={"t": np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])},
        start=0,
        goals=np.array([2], dtype=np.int64),
        horizon=2,
        action_names=("loop", "exit"),
    )
    q = train_tabular(g, g.rewards["t"], TabularConfig(alpha=1.0, gamma=0.5, episodes=50))
    # with α = 1 each update is its target: Q(·, loop) → 1 + 0.5 · Q(·, loop) = 2; without
    # the bootstrap on the truncated step, Q(1, loop) would stay at 1
    assert q[1, 0] == pytest.approx(2.0) and q[0, 0] == pytest.approx(2.0)
    assert q[0, 1] == 0.0 and q[1, 1] == 0.0  # exit pays 0 and ends: no bootstrap


def test_episode_callback_and_steps(monkeypatch) -> None:
    """on_episode is called once per episode with the undiscounted return of that episode."""
    g = make_grid(4, moves=4, horizon=12)
    returns: dict[int, float] = {}
    steps: list[list[float]] = [[]]

    real_step = agents_module.step

    def counting_step(mdp, reward, state, action):
        out = real_step(mdp, reward, state, action)
        steps[-1].append(out[1])
        return out

    def on_episode(i, ret, _q):
        returns[i] = ret
        steps.append([])

    monkeypatch.setattr(agents_module, "step", counting_step)
    train_tabular(g, g.rewards["path"], TabularConfig(episodes=30, seed=2),
                  on_episode=on_episode)
    assert sorted(returns) == list(range(30))
    per_episode = steps[:-1]
    assert len(per_episode) == 30
    for i, rewards in enumerate(per_episode):
        assert 1 <= len(rewards) <= 12
        assert returns[i] == pytest.approx(sum(rewards))


def test_zero_episodes_gives_zero_q() -> None:
    g = make_grid(3)
    q = train_tabular(g, g.rewards["path"], TabularConfig(episodes=0))
    assert not q.any()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"algorithm": "dqn"},
        {"alpha": 0.0},
        {"alpha": 1.5},
        {"gamma": -0.1},
        {"gamma": 1.01},
        {"episodes": -1},
    ],
)
def test_config_validation(kwargs) -> None:
    with pytest.raises(ValueError):
        TabularConfig(**kwargs)


def test_default_config_is_the_papers() -> None:
    cfg = TabularConfig()
    assert (cfg.algorithm, cfg.alpha, cfg.gamma, cfg.episodes) == ("q-learning", 0.1, 0.99, 1000)
    assert (cfg.epsilon_start, cfg.epsilon_decay, cfg.epsilon_min) == (1.0, 0.99, 0.01)


def test_train_from_scratch() -> None:
    g = make_grid(4)
    cfg = TabularConfig(episodes=2000, epsilon_decay=0.998, seed=0)
    res = train_from_scratch(g, PATH_GOLD, cfg)
    assert res.rollout.reached_goal
    assert res.ret == path_return(g, res.rollout.states, res.rollout.actions, PATH_GOLD)
    assert res.ret == 3 * 4 + 195
    assert res.train_seconds >= 0 and res.inference_seconds >= 0
    # the same as training directly on the composed reward
    assert np.array_equal(res.q, train_tabular(g, g.composed_reward(PATH_GOLD), cfg))
    discounted = train_from_scratch(g, PATH_GOLD, cfg, gamma=0.5)
    assert discounted.ret == path_return(
        g, discounted.rollout.states, discounted.rollout.actions, PATH_GOLD, gamma=0.5
    )
