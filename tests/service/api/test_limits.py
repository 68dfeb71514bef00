"""Every cap is a setting, and a request past one gets a 413/422 problem whose ``limit``
member names it; nothing is stored."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest

from app.sdk.client import Client
from tests.helpers import NDJSON, Server, assert_problem, ndjson, stored_counts, unique_name
from tests.service.api.store_helpers import new_model, register, server_with

CAPS = {"max_json_bytes": 2000, "max_body_bytes": 2000, "max_edges_per_request": 40,
        "max_qtable_bytes": 1500, "max_terms": 2, "max_k": 3, "max_candidates": 50,
        "max_horizon": 50, "max_page_size": 10, "max_subgraph_edges": 3,
        "max_solve_work": 500}


@pytest.fixture(scope="module")
def capped(databases) -> Iterator[Server]:
    with server_with(databases, **CAPS) as server:
        yield server


@pytest.fixture(scope="module")
def http(capped) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=capped.base_url, timeout=30) as c:
        yield c


def make_dag(http: httpx.Client) -> tuple[str, int, int]:
    """A DAG 0 -> {1, 2} -> 3 (goal) with two sealed models."""
    env = unique_name("caps")
    register(http, env, 4, 2, [3], horizon=10)
    ids = []
    for task in ("a", "b"):
        model = new_model(http, env, task)["id"]
        body = ndjson({"src": s, "action": a, "dst": d, "q": 0.0, "reward": 1.0}
                      for s, a, d in ((0, 0, 1), (0, 1, 2), (1, 0, 3), (2, 0, 3)))
        r = http.post(f"/models/{model}/edges", content=body, headers={"Content-Type": NDJSON})
        assert r.status_code == 200, r.text
        assert http.post(f"/models/{model}/seal").status_code == 200
        ids.append(model)
    return env, ids[0], ids[1]


@pytest.fixture(scope="module")
def dag(http) -> tuple[str, int, int]:
    return make_dag(http)


def chunks(body: bytes, size: int = 256) -> Iterator[bytes]:
    for i in range(0, len(body), size):
        yield body[i:i + size]


def over_cap(response: httpx.Response, status: int, limit: str) -> dict[str, object]:
    problem = assert_problem(response, status, limit=limit)
    assert str(CAPS[limit]) in str(problem["detail"])
    return problem


# -- request bodies ---------------------------------------------------------------------------


@pytest.mark.parametrize("streamed", [False, True])
def test_a_json_body_over_the_cap_is_413(capped, http, streamed):
    before = stored_counts(capped.database_url)
    body = json.dumps({"name": unique_name("big"), "n_states": 2, "n_actions": 1,
                       "params": {"pad": "x" * 2500}}).encode()
    content = chunks(body) if streamed else body
    response = http.post("/envs", content=content, headers={"Content-Type": "application/json"})
    over_cap(response, 413, "max_json_bytes")
    assert stored_counts(capped.database_url) == before
    small = json.dumps({"name": unique_name("small"), "n_states": 2, "n_actions": 1}).encode()
    assert http.post("/envs", content=chunks(small, 8),
                     headers={"Content-Type": "application/json"}).status_code == 201


@pytest.fixture
def training(http) -> int:
    env = unique_name("caps")
    register(http, env, 50, 2, [49])
    return int(new_model(http, env)["id"])


def lines(n: int, pad: int = 0) -> bytes:
    return b"".join(json.dumps({"src": i, "action": 0, "dst": i + 1, "q": 1.0}).encode()
                    + b" " * pad + b"\n" for i in range(n))


@pytest.mark.parametrize("streamed", [False, True])
def test_an_ingest_body_over_the_byte_cap_is_413_and_stores_nothing(capped, http, training,
                                                                     streamed):
    body = lines(20, pad=80)  # 20 lines (under the line cap), ~2400 bytes
    assert len(body) > CAPS["max_body_bytes"]
    before = stored_counts(capped.database_url)
    response = http.post(f"/models/{training}/edges",
                         content=chunks(body) if streamed else body,
                         headers={"Content-Type": NDJSON})
    over_cap(response, 413, "max_body_bytes")
    assert stored_counts(capped.database_url) == before
    assert http.get(f"/models/{training}").json()["revision"] == 0


@pytest.mark.parametrize(("n", "newline", "ok"), [
    (40, True, True), (40, False, True), (41, True, False), (41, False, False)])
def test_edges_per_request(capped, http, training, n, newline, ok):
    body = lines(n).replace(b" ", b"")
    body = body if newline else body.rstrip(b"\n")
    assert len(body) <= CAPS["max_body_bytes"]
    before = stored_counts(capped.database_url)
    response = http.post(f"/models/{training}/edges", content=chunks(body, 100),
                         headers={"Content-Type": NDJSON})
    if ok:
        assert response.status_code == 200, response.text
        assert response.json()["accepted"] == n
    else:
        over_cap(response, 413, "max_edges_per_request")
        assert stored_counts(capped.database_url) == before


def test_a_qtable_over_its_caps_is_413(capped, http):
    env = unique_name("caps")
    register(http, env, 30, 2, [29])
    model = new_model(http, env)["id"]
    before = stored_counts(capped.database_url)
    # bytes: the Q-table's own cap (lower than the JSON one here)
    big = {"q": [[0.1234567, 0.7654321]] * 30, "next_state": [[-1, -1]] * 30,
           "reward": [[0.1234567, 0.7654321]] * 30}
    size = len(json.dumps(big))
    assert CAPS["max_qtable_bytes"] < size < CAPS["max_json_bytes"]
    over_cap(http.put(f"/models/{model}/qtable", json=big), 413, "max_qtable_bytes")
    # entries: the edges-per-request cap
    many = {"q": [[1, 2]] * 30,
            "next_state": [[(s + 1) % 30, (s + 2) % 30] for s in range(30)]}  # 60 entries
    assert len(json.dumps(many)) < CAPS["max_qtable_bytes"]
    over_cap(http.put(f"/models/{model}/qtable", json=many), 413, "max_edges_per_request")
    assert stored_counts(capped.database_url) == before
    few = {"q": [[1, 2]] * 30, "next_state": [[(s + 1) % 30, -1] for s in range(20)]
           + [[-1, -1]] * 10}
    assert http.put(f"/models/{model}/qtable", json=few).status_code == 200


# -- compose ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "limit"),
    [
        ({"terms": "three"}, "max_terms"),
        ({"k": 4}, "max_k"),
        ({"max_candidates": 51}, "max_candidates"),
        ({"horizon": 51}, "max_horizon"),
    ],
)
def test_compose_caps_are_422(http, dag, extra, limit):
    env, a, b = dag
    terms = [{"model": a}, {"model": b}]
    if extra.get("terms") == "three":
        extra = {"terms": [*terms, {"model": a}]}
    solver = {"max_k": "greedy-k", "max_candidates": "ex-nonzero-discount"}.get(limit, "exact")
    body = {"env": env, "terms": terms, "solver": solver, **extra}
    over_cap(http.post("/compose", json=body), 422, limit)
    at_cap = {"terms": terms, "k": 3, "max_candidates": 50, "horizon": 50}
    key = next(iter(extra))
    ok = http.post("/compose", json={**body, key: at_cap[key]})
    assert ok.status_code == 200, ok.text


def test_the_enumeration_budget_names_its_limit(http, dag):
    env, a, b = dag
    response = http.post("/compose", json={
        "env": env, "terms": [{"model": a}, {"model": b}], "solver": "ex-nonzero-discount",
        "max_candidates": 1})
    problem = assert_problem(response, 422, limit="max_candidates")
    assert "max_candidates = 1" in problem["detail"]


def test_a_solve_estimated_past_the_work_cap_is_422(http, dag):
    env, a, b = dag
    terms = [{"model": a}, {"model": b}]
    # scratch: 1000 episodes (the default) × 2 steps; ex-nonzero-discount: its default budget
    # of 100 000 candidates × 2 steps, plus the 4 edges of its bounds
    for solver, estimate in (("scratch", 2000), ("ex-nonzero-discount", 200_004)):
        response = http.post("/compose", json={"env": env, "terms": terms, "solver": solver})
        problem = over_cap(response, 422, "max_solve_work")
        assert problem["estimate"] == estimate and str(estimate) in str(problem["detail"])
    # under the cap: a smaller budget, and exact's one pass over the DAG's 4 edges
    ok = http.post("/compose", json={"env": env, "terms": terms, "max_candidates": 50,
                                     "solver": "ex-nonzero-discount"})
    assert ok.status_code == 200, ok.text
    assert http.post("/compose", json={"env": env, "terms": terms}).status_code == 200


# -- queries ----------------------------------------------------------------------------------


def test_page_size_and_subgraph_caps(http, dag):
    env, a, _ = dag
    over_cap(http.get("/models", params={"limit": 11}), 422, "max_page_size")
    over_cap(http.get(f"/models/{a}/edges", params={"limit": 11}), 422, "max_page_size")
    assert http.get("/models", params={"limit": 10}).status_code == 200
    # two models × two edges out of the start: 4 labels in one step, over the cap of 3
    over_cap(http.get(f"/envs/{env}/subgraph", params={"depth": 1}), 422, "max_subgraph_edges")
    one = http.get(f"/envs/{env}/subgraph", params={"depth": 1, "model": a})
    assert one.status_code == 200 and len(one.json()["edges"]) == 2


# -- the solvers' time budget -----------------------------------------------------------------


def test_solvers_past_the_time_budget_are_422(databases):
    with server_with(databases, solver_timeout=1e-6) as server, \
            Client(server.base_url, retries=0) as client:
        env, a, b = make_dag(client.http)
        for solver in ("scratch", "ex-nonzero-discount"):
            response = client.http.post("/compose", json={
                "env": env, "terms": [{"model": a}, {"model": b}], "solver": solver})
            problem = assert_problem(response, 422, limit="solver_timeout")
            assert solver in problem["detail"] and "time budget" in problem["detail"]
        # exact is polynomial and does not look at the clock
        response = client.http.post("/compose", json={
            "env": env, "terms": [{"model": a}, {"model": b}]})
        assert response.status_code == 200, response.text


# -- the graph cache's bound ------------------------------------------------------------------


def test_a_graph_past_the_cache_bound_still_composes_without_being_kept(databases):
    with server_with(databases, cache_max_edges=3) as server, \
            Client(server.base_url, retries=0) as client:
        env, a, b = make_dag(client.http)  # four edges: past the bound of three
        body = {"env": env, "terms": [{"model": a}, {"model": b}]}
        first, second = client.compose(body), client.compose(body)
        assert first["return"] == second["return"] == 4.0
        assert first["path"] == second["path"]
        assert not first["stats"]["cache_hit"] and not second["stats"]["cache_hit"]
        # the control: a graph within the bound is kept, and hit the second time
        small = unique_name("small")
        register(client.http, small, 2, 1, [1], horizon=5)
        model = new_model(client.http, small, "a")["id"]
        client.http.post(f"/models/{model}/edges", headers={"Content-Type": NDJSON},
                         content=ndjson([{"src": 0, "action": 0, "dst": 1, "reward": 2.0}]))
        assert client.http.post(f"/models/{model}/seal").status_code == 200
        kept = {"env": small, "terms": [{"model": model}]}
        assert [client.compose(kept)["stats"]["cache_hit"] for _ in range(2)] == [False, True]
