"""A worker streams what it learns into the live server while it trains; then compose."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from app.contract.models import ModelCreate
from app.core.mdp import StochasticMDP
from app.envs.kinds.grid.model import make_grid, slippery
from app.rl import expected
from app.rl.agents import TabularConfig, train_tabular
from app.rl.evaluate import true_optimum
from app.rl.recorder import EdgeBatch, EdgeRecorder, OutcomeRecorder
from app.sdk.client import Client
from app.sdk.worker import StreamConfig, env_create, train_and_stream
from tests.helpers import stored_edges

SIZE = 6
CONFIG = TabularConfig(episodes=300, seed=7)
STREAM = StreamConfig(batch_edges=20, every_episodes=10)
QSTORE = Path(sys.executable).with_name("qstore")


class CountingClient(Client):
    """A client that counts its ingest requests."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.posts = 0

    def post_edges(self, model_id: int, ndjson: bytes) -> int:
        self.posts += 1
        return super().post_edges(model_id, ndjson)


def rows_of(batch: EdgeBatch) -> list[tuple]:
    """A batch as the store orders its edges."""
    return sorted(zip(batch.src.tolist(), batch.action.tolist(), batch.dst.tolist(),
                      batch.q.tolist(), batch.reward.tolist(), batch.visits.tolist(),
                      strict=True))


def recorded_edges(mdp, task: str) -> list[tuple]:
    """The recorder's final edges of the same seeded training, as the store orders them."""
    if isinstance(mdp, StochasticMDP):
        outcomes = OutcomeRecorder(mdp, mdp.rewards[task])
        q = train_tabular(mdp, mdp.rewards[task], CONFIG, outcome_counts=outcomes.counts)
        return rows_of(outcomes.all_edges(q))
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    q = train_tabular(mdp, mdp.rewards[task], CONFIG, recorder)
    return rows_of(recorder.all_edges(q))


def most_successors(rows: list[tuple]) -> int:
    """The most ``dst`` of one ``(src, action)`` among stored edges."""
    return max(Counter((src, action) for src, action, *_ in rows).values())


def test_workers_stream_then_compose_the_optimum(server):
    mdp = make_grid(SIZE)
    models = {}
    with CountingClient(server.base_url) as client:
        for task in ("path", "gold"):
            client.posts = 0
            sealed = train_and_stream(client, mdp, task, CONFIG, STREAM, progress=False)
            models[task] = sealed
            assert sealed["status"] == "ready"
            assert sealed["env"] == mdp.name and sealed["task"] == task
            assert client.posts > 2
            # every ingest bumps the revision and so does the seal: several batches were sent
            # while training, not one at the end
            assert sealed["revision"] == client.posts + 1 > 3
            assert sealed["episodes"] == CONFIG.episodes and sealed["seed"] == CONFIG.seed

            rows = stored_edges(server.database_url, sealed["id"])
            assert rows == recorded_edges(mdp, task)
            assert sealed["n_edges"] == len(rows)

        result = client.compose({"env": mdp.name, "terms": [
            {"model": models["path"]["id"], "weight": 1.0},
            {"model": models["gold"]["id"], "weight": 1.0}]})
    optimum = true_optimum(mdp, {"path": 1.0, "gold": 1.0})
    assert optimum.ret == 3 * SIZE + 195
    assert result["return"] == pytest.approx(optimum.ret)
    assert result["reached_goal"] is True
    assert result["path"][0]["state"] == mdp.start
    assert result["path"][-1]["next_state"] in mdp.goals.tolist()
    assert [p["action_name"] for p in result["path"]][:2] in (["right", "down"],
                                                               ["down", "right"])
    # the path is a real path of the env, and its rewards are the env's
    reward = mdp.composed_reward({"path": 1.0, "gold": 1.0})
    for p in result["path"]:
        assert mdp.next_state[p["state"], p["action"]] == p["next_state"]
        assert p["reward"] == pytest.approx(reward[p["state"], p["action"]])
    assert [t["return"] for t in result["term_returns"]] == pytest.approx(
        [2 * SIZE - 3 + 100, SIZE - 2 + 100])


def test_a_retried_batch_changes_nothing(server):
    """Batches carry absolute values, so sending the last one again (a retry) is harmless."""
    mdp = make_grid(4)
    sent: list[bytes] = []

    class Recording(Client):
        def post_edges(self, model_id: int, ndjson: bytes) -> int:
            sent.append(ndjson)
            return super().post_edges(model_id, ndjson)

    config = TabularConfig(episodes=40, seed=1)
    with Recording(server.base_url) as client:
        client.ensure_env(env_create(mdp))
        model = client.create_model(
            mdp.name, ModelCreate(task="gold", algorithm="q-learning", gamma=config.gamma))
        recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)

        def on_episode(episode, total, q):
            if episode % 5 == 4:
                client.post_edges(model["id"], recorder.drain(q).to_ndjson())

        q = train_tabular(mdp, mdp.rewards["gold"], config, recorder, on_episode)
        client.post_edges(model["id"], recorder.drain(q).to_ndjson())
        rows = stored_edges(server.database_url, model["id"])
        last = [body for body in sent if body][-1]  # nothing changed since it was sent
        assert client.post_edges(model["id"], last) > 0
        assert stored_edges(server.database_url, model["id"]) == rows
    assert rows == rows_of(recorder.all_edges(q))


def test_a_worker_on_a_slip_grid_streams_every_outcome_with_its_count(server):
    mdp = slippery(make_grid(4), 0.2)
    with CountingClient(server.base_url) as client:
        sealed = train_and_stream(client, mdp, "gold", CONFIG, STREAM, progress=False)
        assert client.get_env(mdp.name)["dynamics"] == "stochastic"
    assert sealed["status"] == "ready" and client.posts > 2
    rows = stored_edges(server.database_url, sealed["id"])
    # what was sent last of each (s, a), while it trained, is its final q and counts
    assert rows == recorded_edges(mdp, "gold")
    assert most_successors(rows) == 2  # right or down, each may slip into the other


def test_cli_worker(server):
    completed = subprocess.run(
        [str(QSTORE), "train", "--json", "--server", server.base_url, "--size", "4", "--task",
         "path", "--episodes", "50", "--no-progress"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert completed.returncode == 0, completed.stderr
    model = json.loads(completed.stdout)
    assert model["status"] == "ready" and model["env"] == "grid-4" and model["task"] == "path"
    assert model["n_edges"] > 0
    with Client(server.base_url) as client:
        assert client.get_model(model["id"]) == model
    rows = stored_edges(server.database_url, model["id"])
    assert len(rows) == model["n_edges"]
    assert all(visits > 0 for *_, visits in rows)


def test_cli_worker_on_a_slip_grid_composes_on_both_dynamics(server):
    completed = subprocess.run(
        [str(QSTORE), "train", "--json", "--server", server.base_url, "--size", "4", "--slip",
         "0.2", "--task", "path", "--algorithm", "sarsa", "--episodes", "200", "--no-progress"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert completed.returncode == 0, completed.stderr
    model = json.loads(completed.stdout)
    assert model["env"] == "grid-4-slip0.2" and model["algorithm"] == "sarsa"
    assert most_successors(stored_edges(server.database_url, model["id"])) == 2
    mdp = slippery(make_grid(4), 0.2)
    best = expected.optimal(mdp, mdp.rewards["path"], horizon=mdp.horizon).values[
        mdp.horizon, mdp.start]
    with Client(server.base_url) as client:
        answers = {dynamics: client.compose({
            "env": model["env"], "terms": [{"model": model["id"], "weight": 1.0}],
            "dynamics": dynamics}) for dynamics in ("recorded", "true")}
    assert answers["true"]["expected_return"] == pytest.approx(best, rel=1e-9)
    assert answers["recorded"]["policy"]
    assert answers["recorded"]["expected_return"] > 0
