"""DQN (app/rl/dqn.py; extra ``deep``, skipped without it): the Gymnasium wrapper's observations
and its handling of unavailable actions, seeded determinism, that the network learns, the
export of a trained network as edges, the learning curve's files, and ``qstore train
--algorithm dqn`` against a live server.

Training runs are short (a few thousand steps): the defaults are for real runs.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("gymnasium")

from gymnasium import spaces

from app.core.mdp import TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.envs.kinds.query.embeddings import CACHE_DIR_ENV
from app.envs.kinds.query.model import build_query
from app.rl.dqn import (
    DQNConfig,
    dqn_edges,
    random_policy_return,
    rollout_return,
    state_embedding,
    train_dqn,
    write_curve,
)
from app.rl.evaluate import true_optimum
from app.rl.gym_env import TabularEnv
from app.sdk.client import Client
from tests.helpers import stored_edges, unique_name

QSTORE = Path(sys.executable).with_name("qstore")
SHORT = DQNConfig(total_timesteps=3_000, learning_starts=300, eval_every=500)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def grid4() -> TabularMDP:
    return make_grid(4)


@pytest.fixture(scope="module")
def gold(grid4):
    """One short training, shared by the tests that only read it."""
    return train_dqn(grid4, "gold", SHORT)


def dead_end_mdp() -> TabularMDP:
    """0 -a0-> 1 (goal), 0 -a1-> 2 (a dead end: no action, not a goal)."""
    nxt = np.array([[1, 2], [-1, -1], [-1, -1]], dtype=np.int64)
    reward = np.array([[1.0, 4.0], [0.0, 0.0], [0.0, 0.0]])
    return TabularMDP(name="tiny", kind="test", next_state=nxt, rewards={"r": reward}, start=0,
                      goals=np.array([1]), horizon=5, action_names=("a0", "a1"))


# --- the wrapper --------------------------------------------------------------------------


def test_one_hot_observations_are_the_state_ids(grid4):
    env = TabularEnv(grid4, grid4.rewards["gold"])
    assert env.observation_space == spaces.Discrete(grid4.n_states)
    assert env.action_space == spaces.Discrete(2)
    obs, info = env.reset(seed=3)
    assert int(obs) == grid4.start == info["state"]
    obs, _, _, _, info = env.step(0)  # right
    assert int(obs) == int(grid4.next_state[0, 0]) == info["state"]
    assert env.state_ids(np.array([[[5]], [[7]]])).tolist() == [5, 7]


def test_query_embedding_observations(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path))
    mdp = build_query(cache_dir=tmp_path).mdp
    feats = state_embedding(mdp)
    assert feats.shape[0] == mdp.n_states and 1 <= feats.shape[1] <= 2 * len(
        mdp.params["features"])
    assert not feats[0].any()  # the empty query has no word
    norms = np.linalg.norm(feats[1:], axis=1)
    np.testing.assert_allclose(norms, 1.0)  # lossless: the dropped dimensions were all 0
    env = TabularEnv(mdp, mdp.rewards["closeness"], observation="embedding", features=feats)
    assert isinstance(env.observation_space, spaces.Box)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, feats[mdp.start].astype(np.float32))
    assert env.state_ids(env.all_obs()).tolist() == list(range(mdp.n_states))


def test_grid_embedding_is_coordinates_and_gold_bits():
    mdp = make_grid(4, moves=4)
    feats = state_embedding(mdp)
    assert feats.shape == (mdp.n_states, 2 + 2)
    s = 2 * 16 + 6  # gold bit 1 collected, cell (1, 2)
    np.testing.assert_allclose(feats[s], [1 / 3, 2 / 3, 0.0, 1.0])
    env = TabularEnv(mdp, mdp.rewards["path"], observation="embedding")
    assert env.state_ids(env.all_obs()).tolist() == list(range(mdp.n_states))


def test_an_unavailable_action_is_a_penalised_no_op(grid4):
    env = TabularEnv(grid4, grid4.rewards["gold"], invalid_reward=-0.25)
    assert env.reward_scale == pytest.approx(1 / 100)
    env.reset()
    for _ in range(3):
        env.step(0)  # right, right, right: (0, 3), the right edge
    state = env.state
    assert grid4.next_state[state, 0] < 0
    obs, r, terminated, truncated, info = env.step(0)
    assert int(obs) == state and r == -0.25 and info["invalid"]
    assert not terminated and not truncated and env.steps == 4
    obs, r, terminated, _, info = env.step(1)  # down is available
    assert int(obs) == grid4.next_state[state, 1]
    assert r == pytest.approx(grid4.rewards["gold"][state, 1] / 100)
    # invalid steps count toward the horizon
    env.reset()
    for _ in range(grid4.horizon):
        _, _, terminated, truncated, info = env.step(0)
    assert truncated and not terminated and info["episode_invalid"] == grid4.horizon - 3


def test_goals_and_dead_ends_end_the_episode():
    mdp = dead_end_mdp()
    env = TabularEnv(mdp, mdp.rewards["r"], reward_scale=1.0)
    env.reset()
    _, r, terminated, _, info = env.step(0)
    assert terminated and r == 1.0 and info["reached_goal"] and info["episode_env_return"] == 1
    env.reset()
    _, r, terminated, _, info = env.step(1)
    assert terminated and r == 4.0 and not info["reached_goal"]


def test_bad_settings_are_refused(grid4):
    with pytest.raises(ValueError, match="observation"):
        DQNConfig(observation="pixels")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="total_timesteps"):
        DQNConfig(total_timesteps=0)
    with pytest.raises(ValueError, match="kind"):
        state_embedding(dead_end_mdp())
    with pytest.raises(ValueError, match="does not match"):
        TabularEnv(grid4, np.zeros((3, 2)))


# --- training ------------------------------------------------------------------------------


def test_same_seed_same_network_other_seed_another(grid4, gold):
    again = train_dqn(grid4, "gold", SHORT)
    # CPU, one torch thread: bit for bit (checked on this machine; a tolerance would hide a
    # seeding bug)
    np.testing.assert_array_equal(again.q_table(), gold.q_table())
    assert again.curve.episode_returns == gold.curve.episode_returns
    other = train_dqn(grid4, "gold", replace(SHORT, seed=1))
    assert not np.array_equal(other.q_table(), gold.q_table())


def test_it_learns_the_gold_task(grid4, gold):
    """Greedy after training beats the random policy and reaches the optimum (3000 steps)."""
    reward = grid4.rewards["gold"]
    random_ret = random_policy_return(grid4, reward)
    rollout = gold.rollout()
    after = rollout_return(grid4, rollout, reward)
    optimum = true_optimum(grid4, {"gold": 1.0}).ret
    assert rollout.reached_goal
    assert after > random_ret
    assert after == optimum == 102.0  # both golds, then the target
    # the learning curve: the greedy policy before training does worse
    curve = gold.curve
    assert curve.eval_steps[0] == 0 and curve.eval_steps[-1] == SHORT.total_timesteps
    assert curve.eval_returns[0] < after
    assert len(curve.episode_returns) == len(curve.episode_steps) > 10


def test_on_the_path_task_every_right_down_path_is_optimal(grid4):
    """The path reward telescopes: every right/down path earns 2W − 3 + 100, so a policy can
    only match the random one there; learning shows on the other tasks."""
    result = train_dqn(grid4, "path", replace(SHORT, total_timesteps=1_000))
    reward = grid4.rewards["path"]
    assert rollout_return(grid4, result.rollout(), reward) == pytest.approx(
        random_policy_return(grid4, reward)) == 105.0


def test_training_makes_no_log_folder(grid4, tmp_path, monkeypatch):
    # where SB3's default logger would put its SB3-<time> folder; tempfile caches the
    # temporary directory, so it is cleared for TMPDIR to count in this process
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    assert tempfile.gettempdir() == str(tmp_path)
    train_dqn(grid4, "path", replace(SHORT, total_timesteps=400, learning_starts=100))
    assert not list(tmp_path.glob("SB3-*"))


def test_random_policy_return_is_exact():
    mdp = dead_end_mdp()
    # half the time the goal (1), half the dead end (4)
    assert random_policy_return(mdp, mdp.rewards["r"]) == 2.5


# --- the model's edges ---------------------------------------------------------------------


def test_edges_are_every_available_action_with_the_envs_rewards(grid4, gold):
    batch = dqn_edges(gold)
    valid = grid4.next_state >= 0
    assert len(batch) == int(valid.sum())
    assert valid[batch.src, batch.action].all()  # never an unavailable action
    np.testing.assert_array_equal(batch.dst, grid4.next_state[batch.src, batch.action])
    np.testing.assert_array_equal(batch.reward, grid4.rewards["gold"][batch.src, batch.action])
    np.testing.assert_array_equal(batch.q, gold.q_table()[batch.src, batch.action])


def test_visits_are_the_replay_buffers_transitions(grid4, gold):
    buf = gold.model.replay_buffer
    assert buf is not None and buf.size() == SHORT.total_timesteps  # it kept every step
    batch = dqn_edges(gold)
    visits, noops = gold.visits()
    assert int(batch.visits.sum()) + noops == buf.size()
    states = buf.observations[: buf.size()].reshape(-1)
    actions = buf.actions[: buf.size()].reshape(-1)
    for s, a, v in zip(batch.src.tolist(), batch.action.tolist(), batch.visits.tolist(),
                       strict=True):
        assert v == int(((states == s) & (actions == a)).sum())
    invalid = ~(grid4.next_state[states, actions] >= 0)
    assert noops == int(invalid.sum()) > 0  # exploration tried moving off the grid
    visited = dqn_edges(gold, "visited")
    assert (visited.visits > 0).all() and len(visited) == int((visits > 0).sum())


def test_the_learning_curve_files(tmp_path, gold):
    csv_path, png_path = write_curve(gold.curve, tmp_path, "gold", references={"optimum": 102})
    assert png_path.read_bytes()[:8] == PNG_MAGIC
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    kinds = {r["kind"] for r in rows}
    assert kinds == {"episode", "greedy"}
    assert set(rows[0]) == {"kind", "timestep", "episode", "return", "invalid_actions",
                            "epsilon", "reached_goal"}
    assert sum(r["kind"] == "episode" for r in rows) == len(gold.curve.episode_returns)


# --- the CLI worker against a live server ----------------------------------------------------


def test_cli_trains_streams_and_seals_a_dqn_model(server, tmp_path):
    completed = subprocess.run(
        [str(QSTORE), "train", "--json", "--algorithm", "dqn", "--env", "grid", "--size", "4",
         "--server", server.base_url, "--task", "gold", "--timesteps", "2000",
         "--curve", str(tmp_path), "--no-progress"],
        capture_output=True, text=True, timeout=180, check=False,
    )
    assert completed.returncode == 0, completed.stderr
    model = json.loads(completed.stdout)
    assert model["status"] == "ready" and model["algorithm"] == "dqn"
    assert model["env"] == "grid-4" and model["task"] == "gold" and model["seed"] == 0
    mdp = make_grid(4)
    rows = stored_edges(server.database_url, model["id"])
    assert len(rows) == model["n_edges"] == int((mdp.next_state >= 0).sum())
    # the same seeded training here gives the same network (one thread, the same machine)
    local = train_dqn(mdp, "gold", DQNConfig(total_timesteps=2000))
    q = local.q_table()
    visits, noops = local.visits()
    for src, action, dst, stored_q, reward, n in rows:
        assert mdp.next_state[src, action] == dst
        assert reward == mdp.rewards["gold"][src, action]
        assert stored_q == pytest.approx(q[src, action], rel=1e-6, abs=1e-9)
        assert n == visits[src, action]
    assert sum(r[5] for r in rows) + noops == 2000
    assert (tmp_path / "dqn-grid-4-gold.png").read_bytes()[:8] == PNG_MAGIC
    with Client(server.base_url) as client:
        assert client.request("GET", "/envs/grid-4")["kind"] == "grid"


def test_cli_dqn_models_compose_with_the_dqn_guarantee(server, client):
    mdp = replace(make_grid(4), name=unique_name("grid4dqn"))
    from app.sdk.worker import StreamConfig, train_dqn_and_stream

    models = [
        train_dqn_and_stream(client, mdp, task, replace(SHORT, seed=seed),
                             StreamConfig(every_steps=1_000, batch_edges=7), progress=False)
        for seed, task in enumerate(("path", "gold"))
    ]
    assert all(m["algorithm"] == "dqn" and m["status"] == "ready" for m in models)
    terms = [{"model": m["id"], "weight": 1.0} for m in models]
    greedy = client.compose({"env": mdp.name, "terms": terms, "solver": "dqn-greedy"})
    exact = client.compose({"env": mdp.name, "terms": terms, "solver": "exact"})
    assert greedy["solver"] == "dqn-greedy" and greedy["guarantee"].startswith("none")
    assert "no optimality is claimed" in greedy["guarantee"] and "DQN" in greedy["guarantee"]
    assert "DQN" in exact["guarantee"] and "optimal over the stored graph" in exact["guarantee"]
    assert exact["return"] == 3 * 4 + 195  # every available edge with the env's rewards
    assert greedy["return"] <= exact["return"]
    assert greedy["reached_goal"]


def test_cli_refuses_an_unknown_task_before_training():
    completed = subprocess.run(
        [str(QSTORE), "train", "--algorithm", "dqn", "--env", "grid", "--size", "4",
         "--server", "http://127.0.0.1:9", "--task", "nope", "--no-progress"],
        capture_output=True, text=True, timeout=120, check=False, env={**os.environ},
    )
    assert completed.returncode != 0 and "no task 'nope'" in completed.stderr
    assert "Traceback" not in completed.stderr
