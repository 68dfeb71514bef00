"""Queries: ``GET /models`` (filters, cursor pages), ``GET /models/{id}/edges`` (src / dst
filters, cursor pages), ``GET /envs/{name}/subgraph`` (the union graph, the paper's Fig. 2),
and the ``qstore models`` / ``qstore edges`` verbs."""

from __future__ import annotations

import pytest

from app.cli import main as cli
from tests.helpers import assert_problem, ndjson, post_edges
from tests.service.api.store_helpers import new_model, register

# a: 0 -(0)-> 1 -(0)-> 3, 0 -(1)-> 2 -(1)-> 3 ; b: 0 -(0)-> 1, 1 -(1)-> 2, 2 -(1)-> 3
A = [(0, 0, 1, 1.5, 1.0, 3), (0, 1, 2, 0.5, None, 1), (1, 0, 3, 2.0, 2.0, 4),
     (2, 1, 3, 1.0, 1.0, 2)]
B = [(0, 0, 1, -1.0, -1.0, 7), (1, 1, 2, 3.0, 3.0, 5), (2, 1, 3, 4.0, 4.0, 6)]


def store(client, model, rows):
    body = ndjson({"src": s, "action": a, "dst": d, "q": q, "reward": r, "visits": v}
                  for s, a, d, q, r, v in rows)
    assert post_edges(client.http, model, body).status_code == 200


@pytest.fixture
def env(client, new_name):
    name = new_name("query")
    register(client.http, name, 4, 2, [3], action_names=["left", "right"])
    return name


@pytest.fixture
def models(client, env):
    a = new_model(client.http, env, "a")["id"]
    b = new_model(client.http, env, "b")["id"]
    store(client, a, A)
    store(client, b, B)
    client.seal(a)
    return a, b


def get(client, url, **params):
    response = client.http.get(url, params=params)
    assert response.status_code == 200, response.text
    return response.json()


# -- GET /models ------------------------------------------------------------------------------


def test_models_come_a_page_at_a_time(client, env):
    ids = [new_model(client.http, env, task)["id"] for task in "abaab"]
    seen, cursor, pages = [], None, 0
    while True:
        params = {"env": env, "limit": 2, **({"cursor": cursor} if cursor else {})}
        page = get(client, "/models", **params)
        assert len(page["items"]) <= 2
        seen += [m["id"] for m in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
        assert isinstance(cursor, str)
    assert seen == ids and pages == 3
    # filters and pages together
    a_ids = [ids[i] for i in (0, 2, 3)]
    first = get(client, "/models", env=env, task="a", limit=2)
    assert [m["id"] for m in first["items"]] == a_ids[:2]
    rest = get(client, "/models", env=env, task="a", limit=2, cursor=first["next_cursor"])
    assert [m["id"] for m in rest["items"]] == a_ids[2:] and rest["next_cursor"] is None
    # an exact multiple of the page size ends without an empty page
    two = get(client, "/models", env=env, task="b", limit=2)
    assert len(two["items"]) == 2 and two["next_cursor"] is None


def test_models_page_of_a_status(client, env, models):
    a, b = models
    assert [m["id"] for m in get(client, "/models", env=env, status="ready")["items"]] == [a]
    assert [m["id"] for m in get(client, "/models", env=env, status="training")["items"]] == [b]


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"cursor": "not-a-cursor"}, "cursor"),
        ({"cursor": "eyJlIjpbMCwxXX0"}, "cursor"),  # an edges cursor
        ({"cursor": "e30"}, "cursor"),  # {}
        ({"cursor": "!!!!"}, "cursor"),
        ({"limit": 0}, "limit"),
        ({"limit": 10_001}, "limit"),
        ({"status": "sealed"}, "status"),
    ],
)
def test_bad_model_queries_are_422(client, params, field):
    problem = assert_problem(client.http.get("/models", params=params), 422)
    assert problem.get("field", (problem.get("errors") or [{}])[0].get("field")) == field


def test_page_size_over_the_cap_names_it(client):
    assert_problem(client.http.get("/models", params={"limit": 10_001}), 422,
                   limit="max_page_size")


# -- GET /models/{id}/edges -------------------------------------------------------------------


def edge(row):
    s, a, d, q, r, v = row
    return {"src": s, "action": a, "dst": d, "q": q, "reward": r, "visits": v}


def test_edges_of_a_model(client, models):
    a, _ = models
    page = get(client, f"/models/{a}/edges")
    assert page == {"model": a, "items": [edge(r) for r in A], "next_cursor": None}
    assert get(client, f"/models/{a}/edges", src=0)["items"] == [edge(A[0]), edge(A[1])]
    assert get(client, f"/models/{a}/edges", dst=3)["items"] == [edge(A[2]), edge(A[3])]
    assert get(client, f"/models/{a}/edges", src=1, dst=3)["items"] == [edge(A[2])]
    assert get(client, f"/models/{a}/edges", src=3)["items"] == []


def test_edges_come_a_page_at_a_time(client, models):
    a, _ = models
    seen, cursor = [], None
    while True:
        page = get(client, f"/models/{a}/edges", limit=3, **({"cursor": cursor} if cursor else {}))
        seen += page["items"]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == [edge(r) for r in A]
    first = get(client, f"/models/{a}/edges", dst=3, limit=1)
    rest = get(client, f"/models/{a}/edges", dst=3, limit=1, cursor=first["next_cursor"])
    assert first["items"] + rest["items"] == [edge(A[2]), edge(A[3])]


@pytest.mark.parametrize(
    ("url", "params", "status"),
    [
        ("/models/987654/edges", {}, 404),
        ("/models/{a}/edges", {"src": -1}, 422),
        ("/models/{a}/edges", {"dst": 2**64}, 422),
        ("/models/{a}/edges", {"cursor": "eyJtIjpbMV19"}, 422),  # a models cursor
        ("/models/{a}/edges", {"cursor": "eyJlIjpbMV19"}, 422),  # one key, not two
        ("/models/{a}/edges", {"limit": 10_001}, 422),
    ],
)
def test_bad_edge_queries(client, models, url, params, status):
    assert_problem(client.http.get(url.format(a=models[0]), params=params), status)


# -- GET /envs/{name}/subgraph ----------------------------------------------------------------


def labels(subgraph):
    return {(e["src"], e["dst"]): [(lb["model"], lb["task"], lb["action"], lb["q"])
                                   for lb in e["labels"]]
            for e in subgraph["edges"]}


def test_subgraph_is_the_union_graph_with_every_models_labels(client, env, models):
    a, b = models
    full = get(client, f"/envs/{env}/subgraph", depth=10)
    assert full["env"] == env and full["start"] == 0 and full["depth"] == 10
    assert [(m["id"], m["task"], m["status"]) for m in full["models"]] == [
        (a, "a", "ready"), (b, "b", "training")]
    assert full["nodes"] == [
        {"state": 0, "depth": 0, "goal": False}, {"state": 1, "depth": 1, "goal": False},
        {"state": 2, "depth": 1, "goal": False}, {"state": 3, "depth": 2, "goal": True}]
    assert labels(full) == {
        (0, 1): [(a, "a", 0, 1.5), (b, "b", 0, -1.0)],
        (0, 2): [(a, "a", 1, 0.5)],
        (1, 2): [(b, "b", 1, 3.0)],
        (1, 3): [(a, "a", 0, 2.0)],
        (2, 3): [(a, "a", 1, 1.0), (b, "b", 1, 4.0)],
    }
    first = full["edges"][0]["labels"][0]
    assert (first["action_name"], first["reward"], first["visits"], first["version"]) == (
        "left", 1.0, 3, 1)
    # within one step of the start
    near = get(client, f"/envs/{env}/subgraph", depth=1)
    assert set(labels(near)) == {(0, 1), (0, 2)}
    assert [n["state"] for n in near["nodes"]] == [0, 1, 2]
    assert get(client, f"/envs/{env}/subgraph", depth=0)["edges"] == []
    # from another start, and for some of the models
    assert set(labels(get(client, f"/envs/{env}/subgraph", start=2))) == {(2, 3)}
    only_b = get(client, f"/envs/{env}/subgraph", model=b)
    assert {lb[0] for ls in labels(only_b).values() for lb in ls} == {b}
    assert labels(get(client, f"/envs/{env}/subgraph", status="ready")) == labels(
        get(client, f"/envs/{env}/subgraph", task="a"))
    assert get(client, f"/envs/{env}/subgraph", model=987654)["edges"] == []


@pytest.mark.parametrize(
    ("url", "params", "status"),
    [
        ("/envs/no-such-env/subgraph", {}, 404),
        ("/envs/{env}/subgraph", {"start": 4}, 422),
        ("/envs/{env}/subgraph", {"start": -1}, 422),
        ("/envs/{env}/subgraph", {"depth": -1}, 422),
        ("/envs/{env}/subgraph", {"status": "sealed"}, 422),
    ],
)
def test_bad_subgraph_queries(client, env, url, params, status):
    assert_problem(client.http.get(url.format(env=env), params=params), status)


# -- the CLI verbs ----------------------------------------------------------------------------


def test_cli_models_and_edges(client, server, env, models, capsys):
    a, b = models
    cli(["models", "--server", server.base_url, "--env", env])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["id", "env", "task", "version", "status", "algorithm", "gamma",
                              "edges", "components", "aliases"]
    assert set(out[1]) <= {"-", " "}
    rows = [line.split() for line in out[2:]]
    assert [(int(r[0]), r[2], r[4]) for r in rows] == [(a, "a", "ready"), (b, "b", "training")]
    assert rows[0][-1] == "latest" and rows[0][-2] == "4"

    cli(["models", "--server", server.base_url, "--env", env, "--status", "training"])
    assert [line.split()[0] for line in capsys.readouterr().out.splitlines()[2:]] == [str(b)]

    cli(["edges", str(a), "--server", server.base_url, "--src", "0"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["src", "action", "dst", "q", "reward", "visits"]
    assert [line.split() for line in out[2:]] == [["0", "0", "1", "1.5", "1", "3"],
                                                  ["0", "1", "2", "0.5", "1"]]
    cli(["edges", str(a), "--server", server.base_url, "--limit", "1"])
    assert len(capsys.readouterr().out.splitlines()) == 3

    with pytest.raises(SystemExit) as info:
        cli(["edges", "987654", "--server", server.base_url])
    assert info.value.code == 1
    assert "Not found (404)" in capsys.readouterr().err


# -- values reach the database as parameters, never as SQL -------------------------------------


@pytest.mark.parametrize(
    ("method", "path", "params"),
    [
        ("GET", "/models", {"task": "a\x00b"}),
        ("GET", "/models", {"env": "\x00"}),
        ("GET", "/envs/a%00b", {}),
        ("GET", "/envs/{env}/subgraph", {"task": "\x00"}),
        ("GET", "/envs/{env}/subgraph", {"model": 2**70}),
        ("GET", "/envs/{env}/aliases", {"task": "\x00"}),
        ("GET", "/envs/a%00/aliases", {}),
        ("POST", "/envs/a%00/models", {}),
    ],
)
def test_values_the_database_cannot_take_are_not_5xx(client, env, method, path, params):
    """PostgreSQL refuses NUL in text (a 422 here); SQLite takes it and finds nothing."""
    body = {"task": "t", "algorithm": "external", "gamma": 0.5} if method == "POST" else None
    response = client.http.request(method, path.format(env=env), params=params, json=body)
    assert response.status_code in (200, 404, 422), response.text
    if response.status_code >= 400:
        assert_problem(response, response.status_code)


def test_sql_in_values_is_only_text(client, env, models):
    injected = "a' OR '1'='1"
    assert get(client, "/models", env=env, task=injected)["items"] == []
    assert get(client, "/models", env=f"{env}' --")["items"] == []
    assert get(client, f"/envs/{env}/subgraph", task=injected)["edges"] == []
    assert len(get(client, "/models", env=env)["items"]) == 2  # nothing was dropped
