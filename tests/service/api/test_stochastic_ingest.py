"""Stochastic edges over HTTP, on SQLite and PostgreSQL: several successors of one ``(s, a)``,
each with its own count n(s, a, s'), stored, listed, paged and walked; idempotent re-uploads;
every bad count refused with nothing stored; a compose on the counts as stored."""

from __future__ import annotations

import httpx
import pytest

from tests.helpers import assert_problem, ndjson, post_edges, query, stored_counts, stored_edges
from tests.stochastic_mdps import Problem, reference

N_STATES, N_ACTIONS = 6, 2


def edge(src, action, dst, visits, reward=1.0, **extra):
    return {"src": src, "action": action, "dst": dst, "reward": reward, "visits": visits,
            **extra}


# a slippery step: action 0 of state 0 lands in 1, 2 or back in 0; state 2 has two outcomes too
EDGES = [edge(0, 0, 1, 6, q=0.5), edge(0, 0, 2, 3, 2.0, q=0.5), edge(0, 0, 0, 1, 0.0, q=0.5),
         edge(0, 1, 3, 4), edge(2, 0, 5, 2, 10.0), edge(2, 0, 4, 5, -1.0), edge(3, 1, 5, 1)]
STORED = sorted((e["src"], e["action"], e["dst"], e.get("q"), e["reward"], e["visits"])
                for e in EDGES)


def new_env(http: httpx.Client, name: str, dynamics: str = "stochastic") -> None:
    r = http.post("/envs", json={"name": name, "n_states": N_STATES, "n_actions": N_ACTIONS,
                                 "goals": [5], "horizon": 10, "dynamics": dynamics})
    assert r.status_code == 201, r.text


def new_model(http: httpx.Client, env: str, **extra) -> int:
    r = http.post(f"/envs/{env}/models",
                  json={"task": "t", "algorithm": "external", "gamma": 0.9, **extra})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture
def env(client, new_name) -> str:
    name = new_name("slip")
    new_env(client.http, name)
    return name


@pytest.fixture
def model(client, env) -> int:
    return new_model(client.http, env)


def revision(client, model_id: int) -> int:
    return int(client.http.get(f"/models/{model_id}").json()["revision"])


def test_every_successor_is_stored_with_its_count(client, server, model):
    r = post_edges(client.http, model, ndjson(EDGES))
    assert r.status_code == 200, r.text
    assert r.json() == {"model": model, "accepted": len(EDGES)}
    assert stored_edges(server.database_url, model) == STORED
    got = client.http.get(f"/models/{model}").json()
    assert got["n_edges"] == len(EDGES)
    listed = client.http.get(f"/models/{model}/edges").json()["items"]
    assert [(e["src"], e["action"], e["dst"], e["q"], e["reward"], e["visits"])
            for e in listed] == STORED  # in (src, action, dst) order


def test_a_re_upload_is_idempotent_and_counts_only_grow(client, server, model):
    post_edges(client.http, model, ndjson(EDGES))
    assert post_edges(client.http, model, ndjson(EDGES)).status_code == 200
    assert stored_edges(server.database_url, model) == STORED
    # more episodes: higher counts, a new outcome of (0, 0); the others stay as they were
    more = [edge(0, 0, 1, 9, q=0.75), edge(0, 0, 2, 3, 2.0, q=0.75), edge(0, 0, 3, 2, q=0.75)]
    assert post_edges(client.http, model, ndjson(more)).status_code == 200
    rows = {r[:3]: r[3:] for r in stored_edges(server.database_url, model)}
    assert rows[(0, 0, 1)] == (0.75, 1.0, 9) and rows[(0, 0, 3)] == (0.75, 1.0, 2)
    assert rows[(0, 0, 0)] == (0.5, 0.0, 1)  # not sent again: kept
    assert len(rows) == len(EDGES) + 1


def test_a_line_repeated_in_one_request_keeps_the_last(client, server, model):
    body = ndjson([edge(0, 0, 1, 2), edge(0, 0, 2, 1), edge(0, 0, 1, 5, 3.0)])
    assert post_edges(client.http, model, body).json()["accepted"] == 3
    assert stored_edges(server.database_url, model) == [(0, 0, 1, None, 3.0, 5),
                                                        (0, 0, 2, None, 1.0, 1)]


@pytest.mark.parametrize(
    ("line", "field", "says"),
    [
        (edge(0, 0, N_STATES, 1), "dst", "out of the env's range"),
        (edge(0, 0, -1, 1), "dst", "out of the env's range"),
        (edge(0, 0, 1, 0.25), "visits", "counts, not probabilities"),  # a probability
        (edge(0, 0, 1, 3.0), "visits", "counts, not probabilities"),  # a float, even whole
        (edge(0, 0, 1, True), "visits", "counts, not probabilities"),
        (edge(0, 0, 1, 0), "visits", "1.."),  # seen 0 times: never seen
        (edge(0, 0, 1, -2), "visits", "1.."),
        ({"src": 0, "action": 0, "dst": 1, "reward": 1.0}, "visits", "missing field 'visits'"),
    ],
)
def test_a_bad_count_or_dst_is_422_naming_the_line_and_stores_nothing(
        client, server, model, line, field, says):
    post_edges(client.http, model, ndjson(EDGES))
    before, rows = stored_counts(server.database_url), stored_edges(server.database_url, model)
    rev = revision(client, model)
    body = ndjson([edge(1, 0, 2, 1), edge(1, 1, 2, 1), line])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=3, field=field)
    assert says in problem["detail"], problem
    assert stored_counts(server.database_url) == before
    assert stored_edges(server.database_url, model) == rows
    assert revision(client, model) == rev


def test_a_count_lower_than_the_stored_one_is_422_and_stores_nothing(client, server, model):
    post_edges(client.http, model, ndjson(EDGES))
    rows, rev = stored_edges(server.database_url, model), revision(client, model)
    body = ndjson([edge(0, 0, 1, 7), edge(3, 0, 4, 1), edge(2, 0, 4, 4, -1.0)])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=3, field="visits")
    assert "(src 2, action 0) -> 4" in problem["detail"] and "5" in problem["detail"], problem
    assert stored_edges(server.database_url, model) == rows
    assert revision(client, model) == rev


def test_a_deterministic_env_refuses_a_second_successor_naming_both(client, server, new_name):
    name = new_name("det")
    new_env(client.http, name, "deterministic")
    model = new_model(client.http, name)
    body = ndjson([edge(0, 0, 1, 1), edge(0, 0, 2, 1)])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=2, field="dst")
    assert "dst 2 contradicts line 1 (src 0, action 0) -> 1" in problem["detail"]
    assert stored_edges(server.database_url, model) == []
    assert post_edges(client.http, model, ndjson([edge(0, 0, 1, 1)])).status_code == 200
    problem = assert_problem(post_edges(client.http, model, ndjson([edge(0, 0, 2, 1)])), 422,
                             line=1, field="dst")
    assert "dst 2 contradicts the stored edge (src 0, action 0) -> 1" in problem["detail"]
    assert stored_edges(server.database_url, model) == [(0, 0, 1, None, 1.0, 1)]


def test_a_page_boundary_inside_one_state_action_loses_no_successor(client, model):
    post_edges(client.http, model, ndjson(EDGES))
    seen, cursor = [], None
    while True:
        params = {"limit": 2} if cursor is None else {"limit": 2, "cursor": cursor}
        page = client.http.get(f"/models/{model}/edges", params=params).json()
        seen += [(e["src"], e["action"], e["dst"]) for e in page["items"]]
        if (cursor := page["next_cursor"]) is None:
            break
    assert seen == [r[:3] for r in STORED]
    only = client.http.get(f"/models/{model}/edges", params={"src": 0}).json()["items"]
    assert [(e["action"], e["dst"], e["visits"]) for e in only] == [
        (0, 0, 1), (0, 1, 6), (0, 2, 3), (1, 3, 4)]


def test_the_subgraph_carries_every_successor(client, env, model):
    post_edges(client.http, model, ndjson(EDGES))
    graph = client.http.get(f"/envs/{env}/subgraph", params={"depth": 2}).json()
    got = {(e["src"], e["dst"]): [(lb["action"], lb["visits"]) for lb in e["labels"]]
           for e in graph["edges"]}
    assert got == {(0, 0): [(0, 1)], (0, 1): [(0, 6)], (0, 2): [(0, 3)], (0, 3): [(1, 4)],
                   (2, 4): [(0, 5)], (2, 5): [(0, 2)], (3, 5): [(1, 1)]}
    assert {n["state"] for n in graph["nodes"]} == {0, 1, 2, 3, 4, 5}


def test_a_vector_reward_model_takes_stochastic_edges(client, server, env):
    model = new_model(client.http, env, components=["gold", "time"])
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "reward": [1.0, -1.0], "visits": 2},
                   {"src": 0, "action": 0, "dst": 2, "reward": [0.0, -1.0], "visits": 1}])
    assert post_edges(client.http, model, body).status_code == 200
    listed = client.http.get(f"/models/{model}/edges").json()["items"]
    assert [(e["dst"], e["reward"], e["visits"]) for e in listed] == [
        (1, [1.0, -1.0], 2), (2, [0.0, -1.0], 1)]


def test_a_q_table_is_refused_on_a_stochastic_env(client, server, model):
    before = stored_counts(server.database_url)
    table = {"q": [[0.0, 0.0]] * N_STATES, "next_state": [[1, 2]] * N_STATES}
    problem = assert_problem(client.http.put(f"/models/{model}/qtable", json=table), 422,
                             model=model)
    assert "stochastic" in problem["detail"] and "counts" in problem["detail"]
    assert stored_counts(server.database_url) == before


# every successor is a goal or has a recorded action: 0's action 0 slips to 1 or 2, 1's to the
# goal 3 or back to 0
CHAIN = [edge(0, 0, 1, 3, 1.0), edge(0, 0, 2, 1, 0.0), edge(0, 1, 3, 2, 5.0),
         edge(1, 0, 3, 4, 10.0), edge(1, 0, 0, 4, 0.0), edge(2, 0, 3, 1, -2.0)]


def value_iteration(edges, goals, horizon: int, start: int) -> float:
    """V_H(start) of the counts' P̂ by the tests' plain value iteration
    (:func:`tests.stochastic_mdps.reference`), independent of the service's solver."""
    counts: dict[tuple[int, int], dict[int, int]] = {}
    rewards = {}
    for e in edges:
        counts.setdefault((e["src"], e["action"]), {})[e["dst"]] = e["visits"]
        rewards[e["src"], e["action"], e["dst"]] = e["reward"]
    states = tuple(sorted({s for s, _ in counts} | {e["dst"] for e in edges}))
    problem = Problem(N_ACTIONS, states, (counts,), (rewards,), start, tuple(goals))
    return reference(problem, [1.0], 1.0, horizon).value


def test_a_stored_stochastic_model_composes_on_its_counts(client, new_name):
    """From the counts as ingested to the compose's policy: the expected return is the
    estimated model's optimum, and every successor was loaded for it."""
    name = new_name("slip")
    r = client.http.post("/envs", json={"name": name, "n_states": 4, "n_actions": 2,
                                        "goals": [3], "horizon": 10, "dynamics": "stochastic"})
    assert r.status_code == 201, r.text
    model = new_model(client.http, name)
    assert post_edges(client.http, model, ndjson(CHAIN)).status_code == 200
    client.seal(model)
    for start in (None, 1):  # the env's start (the snapshot), another (the recursive query)
        body = {"env": name, "terms": [{"model": model, "weight": 1}],
                **({} if start is None else {"start": start})}
        answer = client.compose(body)
        want = value_iteration(CHAIN, [3], 10, 0 if start is None else start)
        assert answer["expected_return"] == pytest.approx(want, abs=1e-9)
        assert answer["policy"] and answer["stats"]["edges"] == len(CHAIN)


def test_the_counts_are_exact_in_the_table(server, client, model):
    post_edges(client.http, model, ndjson([edge(0, 0, 1, 2**62), edge(0, 0, 2, 1)]))
    assert query(server.database_url, "SELECT dst, visits FROM edges WHERE model_id = ?"
                 " ORDER BY dst", (model,)) == [(1, 2**62), (2, 1)]
