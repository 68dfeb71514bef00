"""Scale-out: API processes are stateless but for their graph cache, so several of them serve
one database. Two ``qstore serve`` processes started at once on a fresh database (the schema
upgrade is serialized), and ``qstore serve --workers 2`` (upgraded once, before its worker
processes start), all answer the same compose identically."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from alembic.script import ScriptDirectory

from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.sdk.client import Client
from app.sdk.worker import StreamConfig, env_create, train_and_stream
from app.service.store.db import alembic_config
from tests.helpers import ServerProcess, query
from tests.reliability.streams import final_edges, recorded_stream

pytestmark = pytest.mark.slow

MDP = make_grid(8)


def answer(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k != "stats"}


def test_two_api_processes_on_one_database(databases):
    url = databases.new("replicas")
    one, two = ServerProcess(url), ServerProcess(url)
    with ThreadPoolExecutor(2) as pool:  # both upgrade the fresh database at the same time
        list(pool.map(lambda s: s.start(), (one, two)))
    try:
        head = ScriptDirectory.from_config(alembic_config(url)).get_current_head()
        assert query(url, "SELECT version_num FROM alembic_version") == [(head,)]
        with Client(one.base_url) as a, Client(two.base_url) as b:
            # a worker streams through one replica, another worker through the other
            path = train_and_stream(a, MDP, "path", TabularConfig(episodes=300, seed=1),
                                    StreamConfig(), progress=False)
            gold = train_and_stream(b, MDP, "gold", TabularConfig(episodes=300, seed=2),
                                    StreamConfig(), progress=False)
            assert b.get_model(path["id"]) == path and a.get_model(gold["id"]) == gold
            body = {"env": MDP.name, "terms": [{"model": path["id"], "weight": 1.0},
                                               {"model": gold["id"], "weight": 1.0}]}
            first, second = a.compose(body), b.compose(body)
            assert answer(first) == answer(second)
            assert first["return"] == 3 * 8 + 195 and first["reached_goal"]
            for solver in ("exact", "greedy-k"):
                assert answer(a.compose({**body, "solver": solver})) == answer(
                    b.compose({**body, "solver": solver}))

            # one model's batches alternate between the replicas: the same model results
            bodies, final = recorded_stream(MDP, "hazard", TabularConfig(episodes=120, seed=4),
                                            every_episodes=10)
            a.ensure_env(env_create(MDP))
            model = a.http.post(f"/envs/{MDP.name}/models", json={
                "task": "hazard", "algorithm": "q-learning", "gamma": 0.99}).json()["id"]
            for i, nd in enumerate(bodies):
                (a if i % 2 else b).post_edges(model, nd)
            b.seal(model)
            assert a.get_model(model)["n_edges"] == len(final)
    finally:
        one.stop()
        two.stop()


def test_serve_with_two_worker_processes(databases):
    url = databases.new("workers")
    with ServerProcess(url, workers=2) as server, Client(server.base_url) as client:
        models = [train_and_stream(client, MDP, task, TabularConfig(episodes=300, seed=s),
                                   StreamConfig(), progress=False)
                  for s, task in enumerate(("path", "gold"))]
        for model, (s, task) in zip(models, enumerate(("path", "gold")), strict=True):
            assert model["n_edges"] == len(final_edges(MDP, task,
                                                       TabularConfig(episodes=300, seed=s)))
        body = {"env": MDP.name, "terms": [{"model": m["id"], "weight": 1.0} for m in models]}

        def compose(_: int) -> dict[str, Any]:
            with Client(server.base_url) as c:  # a new connection: either process may answer
                return answer(c.compose(body))

        with ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(compose, range(40)))
        assert all(a == answers[0] for a in answers)
        assert answers[0]["return"] == 3 * 8 + 195
