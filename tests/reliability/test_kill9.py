"""``kill -9`` of the server in the middle of a worker's stream of many requests: after a
restart on the same database every acknowledged request is wholly present and the one in
flight wholly absent (or, if the kill came between its commit and its answer, wholly
present); the worker re-sends what was not acknowledged and ends with the model an
uninterrupted run leaves."""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.sdk.client import Client
from app.sdk.worker import env_create
from tests.helpers import NDJSON, ServerProcess, fold_bodies, stored_edges
from tests.reliability.streams import recorded_stream

pytestmark = pytest.mark.slow

MDP = make_grid(8)
CONFIG = TabularConfig(episodes=400, seed=3)
SMALL_BATCH = {"QSTORE_INGEST_BATCH_LINES": "5"}
"""Every request spans several staged batches."""


@pytest.fixture(scope="module")
def stream() -> tuple[list[bytes], list[tuple]]:
    bodies, final = recorded_stream(MDP, "gold", CONFIG, every_episodes=4)
    assert len(bodies) >= 60 and fold_bodies(bodies) == final
    return bodies, final


def new_model(client: Client) -> int:
    client.ensure_env(env_create(MDP))
    model = client.http.post(f"/envs/{MDP.name}/models", json={
        "task": "gold", "algorithm": "q-learning", "gamma": CONFIG.gamma})
    assert model.status_code == 201, model.text
    return int(model.json()["id"])


def post_all(client: Client, model: int, bodies: list[bytes]) -> None:
    for body in bodies:
        client.post_edges(model, body)


@pytest.fixture
def server(databases) -> Iterator[ServerProcess]:
    server = ServerProcess(databases.new("kill9"), env=SMALL_BATCH).start()
    try:
        yield server
    finally:
        server.stop()


def test_kill_9_during_a_request_body(server, stream):
    """The kill lands while a request's body is half sent and several of its batches are
    staged: none of it survives, everything acknowledged before it does."""
    bodies, final = stream
    with Client(server.base_url) as client:
        model = new_model(client)
        k = next(i for i in range(20, len(bodies))
                 if bodies[i].count(b"\n") >= 30)  # a request of many batches
        post_all(client, model, bodies[:k])  # acknowledged, one by one

    half_sent, killed = threading.Event(), threading.Event()
    outcome: list[object] = []

    def slow_body() -> Iterator[bytes]:
        lines = bodies[k].splitlines(keepends=True)
        for i, line in enumerate(lines):
            yield line
            if i == len(lines) // 2:
                half_sent.set()
                killed.wait(60)  # the rest comes only after the kill

    def send() -> None:
        try:
            with httpx.Client(base_url=server.base_url, timeout=60) as http:
                outcome.append(http.post(f"/models/{model}/edges", content=slow_body(),
                                         headers={"Content-Type": NDJSON}))
        except httpx.TransportError as exc:
            outcome.append(exc)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    assert half_sent.wait(30)
    time.sleep(0.5)  # the server has staged the first batches of it
    server.kill()
    killed.set()
    sender.join(30)
    assert len(outcome) == 1 and isinstance(outcome[0], httpx.TransportError)  # never answered

    assert stored_edges(server.database_url, model) == fold_bodies(bodies[:k])
    server.start()  # the same database, the same port
    with Client(server.base_url) as client:
        got = client.get_model(model)
        assert (got["status"], got["revision"]) == ("training", k)  # one bump per request
        assert stored_edges(server.database_url, model) == fold_bodies(bodies[:k])
        post_all(client, model, bodies[k:])  # the worker resumes with the unanswered one
        client.seal(model)
        assert stored_edges(server.database_url, model) == final

        uninterrupted = new_model(client)
        post_all(client, uninterrupted, bodies)
        client.seal(uninterrupted)
    assert stored_edges(server.database_url, uninterrupted) == stored_edges(
        server.database_url, model)


KILLS = 3


def test_kill_9_at_random_moments_while_a_worker_streams(server, stream):
    """A worker posts its stream with the ordinary client, which retries a failed request
    (ingest is idempotent); the server is killed at random moments and started again on the
    same port. At each kill the store holds exactly the acknowledged requests, or those and
    the one in flight whole; the worker carries on by itself and ends with the model."""
    bodies, final = stream
    rng = random.Random(11)
    acknowledged: list[int] = []
    errors: list[BaseException] = []
    with Client(server.base_url) as client:
        model = new_model(client)

    # Kill moments are picked along the stream, not along the clock, and the worker waits at
    # each until the killer is ready: a clock-timed or polled kill can come after the worker
    # has finished (CI once saw the last one miss, the restart before it having been slow).
    targets = sorted(rng.sample(range(5, len(bodies) - 5, 5), KILLS))
    reached = {t: threading.Event() for t in targets}
    go = {t: threading.Event() for t in targets}

    def worker() -> None:
        try:
            with Client(server.base_url, retries=14, backoff=0.05) as client:
                for i, body in enumerate(bodies):
                    if i in reached:
                        reached[i].set()
                        go[i].wait(180)
                    client.post_edges(model, body)
                    acknowledged.append(i)
                    time.sleep(0.01)
        except BaseException as exc:  # reported below
            errors.append(exc)

    thread = threading.Thread(target=worker, daemon=True)
    thread.start()
    states = []
    for target in targets:
        assert reached[target].wait(180), (target, errors)
        go[target].set()
        time.sleep(rng.uniform(0.0, 0.02))  # anywhere inside the request or just after it
        server.kill()
        time.sleep(0.5)  # whatever answer was on the wire has arrived
        n = len(acknowledged)
        stored = stored_edges(server.database_url, model)
        states.append(n)
        assert stored in (fold_bodies(bodies[:n]), fold_bodies(bodies[:n + 1])), n
        server.start()
    thread.join(120)
    assert not thread.is_alive() and errors == [], errors
    assert len(states) == KILLS and states[-1] < len(bodies)  # every kill hit the stream
    assert acknowledged == list(range(len(bodies)))
    assert stored_edges(server.database_url, model) == final
