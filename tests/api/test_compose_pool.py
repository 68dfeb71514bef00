"""Composes run on their own bounded pool, with kernels that release the GIL: the service
keeps answering while a long compose is in flight."""

from __future__ import annotations

import threading

import httpx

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
