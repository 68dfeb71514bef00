"""Versions, aliases (``latest`` implicit, user-set ones MLflow-style), ``task@alias`` compose
terms, and ``DELETE /models/{id}``."""

from __future__ import annotations

import pytest

from tests.helpers import assert_problem, ndjson, post_edges, query, stored_counts
from tests.service.api.store_helpers import new_model, register

# A DAG 0 -> {1, 2} -> 3 (goal). Rewards of a "good" and a "bad" version of one task.
EDGES = [(0, 0, 1), (0, 1, 2), (1, 0, 3), (2, 0, 3)]


def trained(client, env, task, rewards, seal=True):
    """A model of ``task`` whose edges carry ``rewards`` (one per edge of EDGES)."""
    model = new_model(client.http, env, task)["id"]
    body = ndjson({"src": s, "action": a, "dst": d, "q": 0.0, "reward": r, "visits": 1}
                  for (s, a, d), r in zip(EDGES, rewards, strict=True))
    assert post_edges(client.http, model, body).status_code == 200
    if seal:
        client.seal(model)
    return model


@pytest.fixture
def env(client, new_name):
    name = new_name("alias")
    register(client.http, name, 4, 2, [3])
    return name


def compose(client, env, *terms, status=200):
    response = client.http.post("/compose", json={
        "env": env, "terms": [{"model": t, "weight": 1.0} for t in terms]})
    assert response.status_code == status, response.text
    return response.json()


def aliases_in_db(server, model_id):
    return sorted(a for (a,) in query(server.database_url,
                                      "SELECT alias FROM aliases WHERE model_id = ?",
                                      (model_id,)))


def test_latest_is_the_newest_ready_version(client, env):
    v1 = trained(client, env, "path", [1, 0, 1, 0])
    v2 = trained(client, env, "path", [0, 5, 0, 5], seal=False)  # newer, still training
    assert client.get_model(v1)["aliases"] == ["latest"]
    assert client.get_model(v2)["aliases"] == []
    result = compose(client, env, "path@latest")
    assert result["term_returns"][0]["model"] == v1
    assert result["term_returns"][0]["ref"] == "path@latest"
    assert result["return"] == 2.0
    client.seal(v2)
    result = compose(client, env, "path@latest")
    assert (result["term_returns"][0]["model"], result["return"]) == (v2, 10.0)
    assert client.get_model(v1)["aliases"] == []
    assert client.get_model(v2)["aliases"] == ["latest"]
    listed = client.http.get(f"/envs/{env}/aliases").json()
    assert [(a["task"], a["alias"], a["model"], a["version"]) for a in listed] == [
        ("path", "latest", v2, 2)]
    assert listed[0]["updated_at"] is None


def test_set_move_and_delete_an_alias(client, server, env):
    v1 = trained(client, env, "gold", [1, 0, 1, 0])
    v2 = trained(client, env, "gold", [0, 5, 0, 5])
    response = client.http.put(f"/models/{v1}/aliases/champion")
    assert response.status_code == 200, response.text
    body = response.json()
    assert (body["env"], body["task"], body["alias"], body["model"], body["version"]) == (
        env, "gold", "champion", v1, 1)
    assert body["updated_at"] is not None
    assert aliases_in_db(server, v1) == ["champion"]
    assert client.get_model(v1)["aliases"] == ["champion"]
    assert compose(client, env, "gold@champion")["return"] == 2.0

    # setting it on another version moves it: one row, pointing at v2
    assert client.http.put(f"/models/{v2}/aliases/champion").json()["model"] == v2
    assert aliases_in_db(server, v1) == [] and aliases_in_db(server, v2) == ["champion"]
    assert client.get_model(v2)["aliases"] == ["latest", "champion"]
    assert compose(client, env, "gold@champion")["return"] == 10.0
    # setting it again is idempotent
    assert client.http.put(f"/models/{v2}/aliases/champion").status_code == 200
    assert query(server.database_url, "SELECT count(*) FROM aliases a JOIN models m"
                 " ON a.model_id = m.id JOIN envs e ON m.env_id = e.id WHERE e.name = ?",
                 (env,)) == [(1,)]
    resolved = client.http.get(f"/envs/{env}/aliases/gold/champion")
    assert resolved.status_code == 200 and resolved.json()["id"] == v2

    assert client.http.delete(f"/envs/{env}/aliases/gold/champion").status_code == 204
    assert aliases_in_db(server, v2) == []
    assert client.get_model(v2)["aliases"] == ["latest"]  # the model stays
    assert_problem(client.http.delete(f"/envs/{env}/aliases/gold/champion"), 404)
    problem = assert_problem(client.http.post("/compose", json={
        "env": env, "terms": [{"model": v1}, {"model": "gold@champion"}]}), 422,
        term=1, field="terms.1.model")
    assert "gold@champion" in problem["detail"]
    assert_problem(client.http.get(f"/envs/{env}/aliases/gold/champion"), 404)


@pytest.mark.parametrize(
    ("method", "path", "status"),
    [
        ("PUT", "/models/{model}/aliases/latest", 422),
        ("PUT", "/models/{model}/aliases/bad%20name", 422),
        ("PUT", "/models/987654/aliases/champion", 404),
        ("DELETE", "/envs/{env}/aliases/t/latest", 422),
        ("DELETE", "/envs/{env}/aliases/t/never-set", 404),
        ("DELETE", "/envs/no-such-env/aliases/t/champion", 404),
        ("GET", "/envs/no-such-env/aliases", 404),
    ],
)
def test_bad_alias_requests(client, server, env, method, path, status):
    model = new_model(client.http, env)["id"]
    before = stored_counts(server.database_url)
    response = client.http.request(method, path.format(model=model, env=env))
    assert_problem(response, status)
    assert stored_counts(server.database_url) == before
    assert query(server.database_url, "SELECT count(*) FROM aliases WHERE model_id = ?",
                 (model,)) == [(0,)]


def test_alias_terms_resolve_within_the_compose_env(client, env, new_name):
    other = new_name("alias")
    register(client.http, other, 4, 2, [3])
    theirs = trained(client, other, "path", [1, 1, 1, 1])
    assert client.http.put(f"/models/{theirs}/aliases/champion").status_code == 200
    for ref in ("path@champion", "path@latest"):
        assert_problem(client.http.post("/compose", json={
            "env": env, "terms": [{"model": ref}]}), 422, term=0)
    # an alias on a model still training: the usual 409
    mine = trained(client, env, "path", [1, 1, 1, 1], seal=False)
    client.http.put(f"/models/{mine}/aliases/candidate")
    assert_problem(client.http.post("/compose", json={
        "env": env, "terms": [{"model": "path@candidate"}]}), 409, model=mine)
    # not a ref at all
    assert_problem(client.http.post("/compose", json={
        "env": env, "terms": [{"model": "path"}]}), 422)


def test_delete_a_model_removes_its_edges_and_aliases(client, server, env):
    v1 = trained(client, env, "path", [1, 0, 1, 0])
    v2 = trained(client, env, "path", [0, 5, 0, 5])
    client.http.put(f"/models/{v2}/aliases/champion")
    first = compose(client, env, v2)
    assert compose(client, env, v2)["stats"]["cache_hit"]  # the graph is cached now
    assert first["return"] == 10.0

    before = stored_counts(server.database_url)
    response = client.http.delete(f"/models/{v2}")
    assert response.status_code == 204 and response.content == b""
    after = stored_counts(server.database_url)
    assert after["models"] == before["models"] - 1
    assert after["edges"] == before["edges"] - len(EDGES)
    assert query(server.database_url, "SELECT count(*) FROM edges WHERE model_id = ?",
                 (v2,)) == [(0,)]
    assert aliases_in_db(server, v2) == []

    # the cache never serves it: the compose reads the models' rows each time
    assert_problem(client.http.post("/compose", json={"env": env, "terms": [{"model": v2}]}),
                   404, model=v2)
    assert_problem(client.http.post("/compose", json={
        "env": env, "terms": [{"model": "path@champion"}]}), 422, term=0)
    assert_problem(client.http.get(f"/models/{v2}"), 404, model=v2)
    assert_problem(client.http.delete(f"/models/{v2}"), 404, model=v2)
    # latest falls back to the version before
    result = compose(client, env, "path@latest")
    assert (result["term_returns"][0]["model"], result["return"]) == (v1, 2.0)
    assert stored_counts(server.database_url) == after


def test_delete_a_model_in_training_and_ids_are_never_reused(client, server, env):
    model = new_model(client.http, env)["id"]
    post_edges(client.http, model, ndjson([{"src": 0, "action": 0, "dst": 1, "q": 1.0}]))
    assert client.http.delete(f"/models/{model}").status_code == 204
    assert_problem(post_edges(client.http, model, ndjson(
        [{"src": 0, "action": 0, "dst": 1, "q": 1.0}])), 404)
    assert query(server.database_url, "SELECT count(*) FROM edges WHERE model_id = ?",
                 (model,)) == [(0,)]
    # the deleted model was the newest: its id still names nothing ever again
    again = new_model(client.http, env)
    assert again["id"] > model
    assert again["version"] == 1  # versions count the task's existing models


def test_bad_delete_requests(client, server):
    before = stored_counts(server.database_url)
    for path in ("/models/0", "/models/abc"):
        assert_problem(client.http.delete(path), 422)
    assert_problem(client.http.delete("/models/987654"), 404, model=987654)
    assert stored_counts(server.database_url) == before


def test_a_model_deleted_while_its_edges_stream_in_keeps_none(client, server, env):
    import threading
    import time

    import httpx

    model = new_model(client.http, env)["id"]
    gate = threading.Event()

    def body():
        yield b'{"src": 0, "action": 0, "dst": 1, "q": 1.0}\n'
        gate.wait(10)
        yield b'{"src": 1, "action": 0, "dst": 3, "q": 1.0}\n'

    result = {}

    def send():
        with httpx.Client(base_url=server.base_url, timeout=30) as http:
            result["response"] = http.post(f"/models/{model}/edges", content=body(),
                                           headers={"Content-Type": "application/x-ndjson"})

    sender = threading.Thread(target=send)
    sender.start()
    time.sleep(0.3)  # the request is in flight, its body half sent
    assert client.http.delete(f"/models/{model}").status_code == 204
    gate.set()
    sender.join(30)
    assert_problem(result["response"], 404, model=model)
    assert query(server.database_url, "SELECT count(*) FROM edges WHERE model_id = ?",
                 (model,)) == [(0,)]


def test_cli_compose_names_models_by_alias(client, server, env, capsys):
    import json

    from app.cli import main as cli

    v1 = trained(client, env, "path", [1, 0, 1, 0])
    client.http.put(f"/models/{v1}/aliases/champion")
    cli(["compose", "--server", server.base_url, "--env", env, "--term", "path@champion:2",
         "--term", f"{v1}", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert [(t["model"], t["weight"], t["ref"]) for t in result["term_returns"]] == [
        (v1, 2.0, "path@champion"), (v1, 1.0, None)]
    assert result["return"] == 6.0
