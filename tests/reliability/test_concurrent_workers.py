"""Eight workers streaming into one server at once, on SQLite (WAL) and on PostgreSQL: every
edge exact afterwards, no deadlock (every worker ends within its time bound), no 5xx but a
503 the client retried."""

from __future__ import annotations

import json
import random
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.sdk.worker import StreamConfig, train_and_stream
from tests.helpers import stored_counts, stored_edges
from tests.reliability.streams import StatusLog, final_edges

pytestmark = pytest.mark.slow

WORKERS = 8
TIME_BOUND = 180.0
"""Seconds for the whole stream: a deadlock shows as a worker that never finishes."""
CONFIG = TabularConfig(episodes=200)
STREAM = StreamConfig(batch_edges=10, every_episodes=4)
JOBS = [(task, seed) for task in ("path", "gold", "hazard", "step-cost") for seed in (1, 2)]
"""Two workers per task: they create versions of the same task at the same moment."""


@pytest.fixture(scope="module")
def server_url(databases):
    url = databases.new("eight-workers")
    with running_server(url) as base:
        yield base, url


def test_eight_workers_stream_into_one_server(server_url):
    base, url = server_url
    mdp = make_grid(6)
    log = StatusLog()
    start = threading.Barrier(WORKERS)

    def work(task: str, seed: int) -> dict[str, Any]:
        with log.watch(Client(base, retries=8, backoff=0.05)) as client:
            start.wait(30)  # all register the env and their models at once
            return train_and_stream(client, mdp, task, TabularConfig(episodes=200, seed=seed),
                                    STREAM, progress=False)

    with ThreadPoolExecutor(WORKERS) as pool:
        futures = [pool.submit(work, task, seed) for task, seed in JOBS]
        models = [f.result(timeout=TIME_BOUND) for f in futures]

    assert log.server_errors == {}, log.counts
    assert log.total > 8 * 20, log.counts  # many requests each, overlapping in time
    for (task, seed), model in zip(JOBS, models, strict=True):
        expected = final_edges(mdp, task, TabularConfig(episodes=200, seed=seed))
        assert model["status"] == "ready" and model["n_edges"] == len(expected)
        assert stored_edges(url, model["id"]) == expected, (task, seed)
    for task in {t for t, _ in JOBS}:
        assert sorted(m["version"] for (t, _), m in zip(JOBS, models, strict=True)
                      if t == task) == [1, 2]
    counts = stored_counts(url)
    assert counts["envs"] == 1 and counts["models"] == WORKERS
    assert counts["edges"] == sum(m["n_edges"] for m in models)


def test_eight_writers_into_one_model(server_url, new_name):
    """Raw NDJSON posts of overlapping edges into the same model from eight threads: the
    merges of one model serialize on its row (no deadlock on PostgreSQL, where their row locks
    overlap), and the model ends with every key exactly once."""
    base, url = server_url
    n_states, n_actions, requests_each = 400, 4, 12
    with Client(base) as client:
        env = new_name("shared")
        client.http.post("/envs", json={"name": env, "n_states": n_states,
                                        "n_actions": n_actions, "goals": [n_states - 1]})
        model = client.http.post(f"/envs/{env}/models", json={
            "task": "t", "algorithm": "external", "gamma": 0.9}).json()["id"]

    def value(s: int, a: int) -> dict[str, Any]:
        # absolute values, a function of the key: whichever write lands last, it is the same
        return {"src": s, "action": a, "dst": (s * 7 + a) % n_states, "q": s + a / 10,
                "reward": float(a), "visits": s}

    log = StatusLog()

    def writer(seed: int) -> int:
        rng = random.Random(seed)
        sent = 0
        with log.watch(Client(base, retries=8, backoff=0.05)) as client:
            for _ in range(requests_each):
                keys = rng.sample([(s, a) for s in range(n_states) for a in range(n_actions)],
                                  300)
                keys.sort(key=lambda k: -k[0])  # descending: against the merge's own order
                body = "".join(json.dumps(value(s, a)) + "\n" for s, a in keys).encode()
                sent += client.post_edges(model, body)
        return sent

    with ThreadPoolExecutor(WORKERS) as pool:
        sent = sum(f.result(timeout=TIME_BOUND)
                   for f in [pool.submit(writer, seed) for seed in range(WORKERS)])
    assert sent == WORKERS * requests_each * 300
    assert log.server_errors == {}, log.counts
    rows = stored_edges(url, model)
    assert len({(r[0], r[1]) for r in rows}) == len(rows)
    for s, a, dst, q, reward, visits in rows:
        assert (dst, q, reward, visits) == tuple(list(value(s, a).values())[2:])
    with Client(base) as client:
        assert client.get_model(model)["revision"] == WORKERS * requests_each
