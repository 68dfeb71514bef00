"""The one Gymnasium env over a TabularMDP (app/rl/gym_env.py), on Grid World."""

from __future__ import annotations

import numpy as np
import pytest

from app.envs.kinds.grid.model import TARGET_BONUS, make_grid

pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env

from app.rl.gym_env import TabularEnv

PATH_GOLD = {"path": 1.0, "gold": 1.0}
RIGHT, DOWN, LEFT, UP = 0, 1, 2, 3


def _env(g, reward, **kwargs):
    return TabularEnv(g, reward, reward_scale=1.0, **kwargs)


def test_it_is_a_gymnasium_env():
    g = make_grid(3)
    env = _env(g, g.rewards["path"])
    check_env(env, skip_render_check=True)  # gymnasium's own checks of the API
    assert (env.observation_space.n, env.action_space.n) == (9, 2)


def test_reset_and_step_shape():
    g = make_grid(3)
    env = _env(g, g.rewards["path"])
    state, info = env.reset(seed=123)
    assert state == g.start and info["state"] == g.start
    assert info["action_mask"].tolist() == [1, 1]
    s2, r, terminated, truncated, info = env.step(RIGHT)
    assert (int(s2), r, terminated, truncated, info["state"]) == (1, 1.0, False, False, 1)
    env.step(RIGHT)  # the top right cell: only down is available
    assert env.step(RIGHT)[4]["action_mask"].tolist() == [0, 1]


def test_terminates_on_target():
    g = make_grid(3)
    env = _env(g, g.composed_reward(PATH_GOLD))
    env.reset()
    total, done = 0.0, False
    for i, a in enumerate([RIGHT, DOWN] * 2):
        _s, r, done, truncated, info = env.step(a)
        total += r
        assert not truncated
        assert done == (i == 3)
    assert done and total == 3 * 3 + 195 and info["reached_goal"]
    assert env.reset()[0] == 0  # reset really resets
    assert int(env.step(DOWN)[0]) == 3


def test_truncates_at_horizon_and_a_goal_at_the_horizon_is_terminated():
    g = make_grid(4, moves=4, horizon=3)
    env = _env(g, g.rewards["step-cost"])
    env.reset()
    assert [env.step(a)[2:4] for a in (RIGHT, LEFT, RIGHT)] == [
        (False, False), (False, False), (False, True)]
    g2 = make_grid(2, horizon=2)
    env2 = _env(g2, g2.rewards["gold"])
    env2.reset()
    assert env2.step(RIGHT)[2:4] == (False, False)
    _, r, terminated, truncated, _ = env2.step(DOWN)
    assert (r, terminated, truncated) == (TARGET_BONUS, True, False)


def test_an_unavailable_action_is_a_no_op():
    """DQN has no action mask: an unavailable (or out-of-range) action keeps the state and
    earns ``invalid_reward``."""
    g = make_grid(3, moves=4)
    env = _env(g, g.rewards["path"], invalid_reward=-0.25)
    env.reset()
    for bad in (LEFT, UP, -1, 4, 99):
        s, r, terminated, _, info = env.step(bad)
        assert (int(s), r, terminated, info["invalid"]) == (0, -0.25, False, True)
    assert int(env.step(RIGHT)[0]) == 1


def test_the_reward_table_must_fit():
    g = make_grid(3)
    with pytest.raises(ValueError, match="does not match"):
        TabularEnv(g, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="does not match"):
        TabularEnv(g, np.zeros((9, 2, 2, 2)))


def test_a_reward_vector_of_tasks():
    """A last axis of k: each step's reward is the k tasks' rewards of the transition."""
    g = make_grid(3)
    tasks = ["path", "gold"]
    env = _env(g, np.stack([g.rewards[t] for t in tasks], axis=-1), invalid_reward=-0.5)
    env.reset(seed=0)
    _, r, *_ = env.step(RIGHT)
    assert r.tolist() == [float(g.rewards[t][0, RIGHT]) for t in tasks]
    env.step(RIGHT)
    _, r, _, _, info = env.step(RIGHT)  # unavailable
    assert info["invalid"] and r.tolist() == [-0.5, -0.5]
    _, r, *_ = env.step(DOWN)
    assert r.tolist() == [float(g.rewards[t][2, DOWN]) for t in tasks]
