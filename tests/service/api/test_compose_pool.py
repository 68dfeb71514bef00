"""Composes run on their own bounded pool, with kernels that release the GIL: the service
keeps answering while a long compose is in flight."""

from __future__ import annotations

import itertools
import threading
import time
from typing import Any

import httpx
from fastapi.testclient import TestClient

from app.service.api import compose as compose_route
from app.service.config import Settings
from app.service.main import create_app
from app.service.store.db import upgrade
from tests.helpers import ndjson, post_edges

W = 40
GOAL = W * W
"""States 1..W² are a W×W grid with four moves (cycles everywhere) and +1 on every edge, the
last cell the goal: with γ = 1 their best returns grow with every step, so backward induction
runs all of the horizon's 10 000 passes. The start, 0, steps to the goal for 1 or into the
grid for −10¹²: its best path stays one step, so the response is small and the compose's time
is the solve's."""


def edges() -> list[dict[str, float | int]]:
    out: list[dict[str, float | int]] = [
        {"src": 0, "action": 0, "dst": GOAL, "q": 0.0, "reward": 1.0},
        {"src": 0, "action": 1, "dst": 1, "q": 0.0, "reward": -1e12},
    ]
    for s in range(W * W):
        r, c = divmod(s, W)
        for a, (dr, dc) in enumerate(((0, 1), (1, 0), (0, -1), (-1, 0))):
            if 0 <= r + dr < W and 0 <= c + dc < W:
                out.append({"src": s + 1, "action": a, "dst": (r + dr) * W + c + dc + 1,
                            "q": 0.0, "reward": 1.0})
    return out


def test_health_answers_while_a_long_compose_runs(client, new_name) -> None:
    env = new_name("pool")
    http = client.http
    r = http.post("/envs", json={"name": env, "n_states": W * W + 1, "n_actions": 4,
                                 "goals": [GOAL], "horizon": 10_000})
    assert r.status_code == 201, r.text
    models = []
    for task in ("a", "b"):
        r = http.post(f"/envs/{env}/models", json={"task": task, "algorithm": "external",
                                                   "gamma": 1.0})
        model = r.json()["id"]
        assert post_edges(http, model, ndjson(edges())).status_code == 200
        client.seal(model)
        models.append(model)
    body = {"env": env, "terms": [{"model": m} for m in models]}
    first = http.post("/compose", json=body, timeout=120)  # loads and caches the graph
    assert first.status_code == 200, first.text
    assert first.json()["stats"]["iterations"] == 10_000
    assert [step["action"] for step in first.json()["path"]] == [0]

    result: dict[str, httpx.Response] = {}
    sent = threading.Event()
    other = httpx.Client(base_url=str(http.base_url), timeout=120)

    def long_compose() -> None:
        sent.set()
        result["compose"] = other.post("/compose", json=body)

    thread = threading.Thread(target=long_compose)
    thread.start()
    sent.wait()
    answered = 0
    # A compose holding the GIL would let through only what came before its solve began (a
    # couple of requests at most: it is a cache hit); here /health keeps answering until the
    # compose is done.
    while thread.is_alive():
        health = http.get("/health")
        assert health.status_code == 200
        if thread.is_alive():
            answered += 1
    thread.join()
    other.close()
    assert result["compose"].status_code == 200
    assert result["compose"].json()["stats"]["cache_hit"] is True
    assert answered >= 10, answered


def store_grid(http: Any, env: str, horizon: int) -> dict[str, Any]:
    """The grid's env and two sealed models on it; the compose body of both."""
    r = http.post("/envs", json={"name": env, "n_states": W * W + 1, "n_actions": 4,
                                 "goals": [GOAL], "horizon": horizon})
    assert r.status_code == 201, r.text
    models = []
    for task in ("a", "b"):
        model = http.post(f"/envs/{env}/models", json={"task": task, "algorithm": "external",
                                                        "gamma": 1.0}).json()["id"]
        assert post_edges(http, model, ndjson(edges())).status_code == 200
        assert http.post(f"/models/{model}/seal").status_code == 200
        models.append(model)
    return {"env": env, "terms": [{"model": m} for m in models]}


def test_the_pool_runs_two_cold_composes_at_once(databases, monkeypatch) -> None:
    """Two composes sent together run on two of the pool's threads at the same time (each
    waits at a barrier that only both together pass, so one after the other would time out),
    both cold (the same two models, in two orders: two graphs), and each answers what the
    same compose answers from the cache afterwards."""
    url = databases.new("pool")
    upgrade(url)
    real = compose_route.run_compose
    spans: list[tuple[str, float, float]] = []
    both_in = threading.Barrier(2, timeout=60)

    def observed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()  # from its start on its pool thread, past the barrier
        both_in.wait()
        result = real(*args, **kwargs)
        spans.append((threading.current_thread().name, t0, time.perf_counter()))
        return result

    app = create_app(Settings(database_url=url, compose_workers=2))
    with TestClient(app) as web:
        body = store_grid(web, "pool-two", 200)
        monkeypatch.setattr(compose_route, "run_compose", observed)
        bodies = [body, {**body, "terms": body["terms"][::-1]}]
        answers: dict[int, httpx.Response] = {}

        def send(i: int) -> None:
            answers[i] = web.post("/compose", json=bodies[i])

        senders = [threading.Thread(target=send, args=(i,)) for i in range(2)]
        for sender in senders:
            sender.start()
        for sender in senders:
            sender.join()
        monkeypatch.setattr(compose_route, "run_compose", real)
        assert [answers[i].status_code for i in range(2)] == [200, 200], answers
        assert [answers[i].json()["stats"]["cache_hit"] for i in range(2)] == [False, False]
        (a, t0, t1), (b, u0, u1) = spans
        assert a != b and a.startswith("qstore-compose") and b.startswith("qstore-compose")
        assert t0 < u1 and u0 < t1  # the two composes' intervals overlap
        assert len(app.state.cache) == 2
        for i in range(2):
            again = web.post("/compose", json=bodies[i]).json()
            assert again["stats"]["cache_hit"] is True
            assert answers[i].json()["path"] == again["path"]
            assert answers[i].json()["return"] == again["return"]


def test_one_worker_runs_composes_one_at_a_time(databases, monkeypatch) -> None:
    """With ``QSTORE_COMPOSE_WORKERS=1`` the second compose waits for the first: their
    intervals do not overlap (the pool bounds the composes in flight)."""
    url = databases.new("pool")
    upgrade(url)
    real = compose_route.run_compose
    spans: list[tuple[float, float]] = []
    inside = threading.Lock()

    def observed(*args: Any, **kwargs: Any) -> Any:
        assert inside.acquire(blocking=False), "two composes at once on one worker"
        try:
            t0 = time.perf_counter()
            result = real(*args, **kwargs)
            spans.append((t0, time.perf_counter()))
            return result
        finally:
            inside.release()

    app = create_app(Settings(database_url=url, compose_workers=1))
    with TestClient(app) as web:
        body = store_grid(web, "pool-one", 200)
        monkeypatch.setattr(compose_route, "run_compose", observed)
        answers: list[httpx.Response] = []
        senders = [threading.Thread(target=lambda: answers.append(web.post("/compose",
                                                                            json=body)))
                   for _ in range(3)]
        for sender in senders:
            sender.start()
        for sender in senders:
            sender.join()
        assert [a.status_code for a in answers] == [200, 200, 200]
        spans.sort()
        assert all(end <= start for (_, end), (start, _) in itertools.pairwise(spans))
