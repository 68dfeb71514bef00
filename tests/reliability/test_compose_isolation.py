"""A compose while workers stream into other versions of the same tasks answers from sealed
models only, and the same answer before, during and after the streams."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.sdk.client import ApiError, Client
from app.sdk.server_process import running_server
from app.sdk.worker import StreamConfig, train_and_stream
from tests.reliability.streams import StatusLog

pytestmark = pytest.mark.slow

TIME_BOUND = 180.0
STREAMERS = 4


def answer(result: dict[str, Any]) -> dict[str, Any]:
    """A compose's answer without its timings."""
    return {k: v for k, v in result.items() if k != "stats"} | {
        "edges": result["stats"]["edges"], "states": result["stats"]["states"]}


def test_compose_during_streams_into_other_versions(databases):
    url = databases.new("isolation")
    mdp = make_grid(8)
    with running_server(url) as base, Client(base) as client:
        sealed = [train_and_stream(client, mdp, task, TabularConfig(episodes=300, seed=i),
                                   StreamConfig(), progress=False)
                  for i, task in enumerate(("path", "gold"))]
        body = {"env": mdp.name, "terms": [{"model": m["id"], "weight": 1.0} for m in sealed]}
        before = answer(client.compose(body))
        assert before["reached_goal"]

        log = StatusLog()
        done = threading.Event()
        streaming: list[int] = []

        def stream(task: str, seed: int) -> dict[str, Any]:
            with log.watch(Client(base, retries=8, backoff=0.05)) as worker:
                return train_and_stream(worker, mdp, task, TabularConfig(episodes=300, seed=seed),
                                        StreamConfig(batch_edges=10, every_episodes=3),
                                        progress=False)

        with ThreadPoolExecutor(STREAMERS) as pool:
            futures = [pool.submit(stream, task, 10 + i)
                       for i, task in enumerate(["path", "gold"] * (STREAMERS // 2))]
            threading.Thread(target=lambda: ([f.exception() for f in futures], done.set()),
                             daemon=True).start()
            during = []
            refused = 0
            while not done.is_set():
                during.append(answer(client.compose(body)))
                page = client.http.get("/models", params={
                    "env": mdp.name, "status": "training", "limit": 100}).json()
                training = page["items"] if isinstance(page, dict) else page
                streaming.extend(m["id"] for m in training)
                if training:  # a model in training is never composed
                    mixed = {**body, "terms": [*body["terms"],
                                               {"model": training[0]["id"], "weight": 1.0}]}
                    try:
                        client.compose(mixed)
                    except ApiError as exc:
                        assert exc.status == 409, exc.problem
                        refused += 1
                    else:  # it was sealed in between: then and only then it composes
                        assert client.get_model(training[0]["id"])["status"] == "ready"
            new_versions = [f.result(timeout=TIME_BOUND) for f in futures]

        after = answer(client.compose(body))
        assert log.server_errors == {}, log.counts
        print(f"{len(during)} composes, {refused} refused, {log.total} ingest requests")
        assert len(during) >= 10 and refused >= 5 and set(streaming)  # they overlapped
        assert all(d == before for d in during)
        assert after == before
        assert sorted(m["version"] for m in new_versions) == [2, 2, 3, 3]
        # once sealed, the new versions compose like any other
        latest = {"env": mdp.name, "terms": [{"model": m["id"], "weight": 1.0}
                                             for m in new_versions[:2]]}
        assert client.compose(latest)["reached_goal"]
