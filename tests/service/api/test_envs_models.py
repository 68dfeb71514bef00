"""Health, envs and models over HTTP against the live server."""

from __future__ import annotations

from datetime import datetime, timedelta

import pytest
from fastapi.testclient import TestClient

from app.sdk.client import ApiError
from app.service.config import Settings
from app.service.main import create_app
from tests.helpers import assert_problem, kind_of, ndjson, post_edges, stored_counts


def make_env(client, env_name, **extra):
    body = {"name": env_name, "n_states": 5, "n_actions": 2, "goals": [4], **extra}
    return client.http.post("/envs", json=body)


def make_model(client, env, task="a", **extra):
    body = {"task": task, "algorithm": "external", "gamma": 0.9, **extra}
    response = client.http.post(f"/envs/{env}/models", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def test_health_and_ready(client, server):
    for path in ("/health", "/ready"):
        response = client.http.get(path)
        assert response.status_code == 200
        assert response.json() == {"status": "ok", "database": kind_of(server.database_url)}


def test_create_get_list_env(client, new_name):
    name = new_name("env")
    response = make_env(client, name, action_names=["left", "right"], start=1, goals=[4, 3, 4],
                        horizon=7, kind="test", params={"size": 3})
    assert response.status_code == 201, response.text
    assert response.headers["location"] == f"/envs/{name}"
    env = response.json()
    assert env["name"] == name
    assert (env["n_states"], env["n_actions"], env["start"], env["horizon"]) == (5, 2, 1, 7)
    assert env["goals"] == [3, 4]  # sorted, deduplicated
    assert env["action_names"] == ["left", "right"]
    assert (env["kind"], env["params"]) == ("test", {"size": 3})
    assert isinstance(env["id"], int)
    assert datetime.fromisoformat(env["created_at"]).tzinfo is not None

    got = client.http.get(f"/envs/{name}")
    assert got.status_code == 200
    assert got.json() == env
    listed = client.http.get("/envs").json()
    assert [e for e in listed if e["name"] == name] == [env]


def test_env_defaults(client, new_name):
    name = new_name("env")
    env = client.http.post("/envs", json={"name": name, "n_states": 3, "n_actions": 1}).json()
    assert (env["start"], env["goals"], env["horizon"]) == (0, [], 100)
    assert env["action_names"] is None and env["kind"] is None and env["params"] is None
    assert env["dynamics"] == "deterministic"


def test_stochastic_env_says_so_in_every_answer(client, new_name):
    name = new_name("env")
    response = make_env(client, name, dynamics="stochastic")
    assert response.status_code == 201, response.text
    assert response.json()["dynamics"] == "stochastic"
    assert client.http.get(f"/envs/{name}").json()["dynamics"] == "stochastic"
    assert [e["dynamics"] for e in client.http.get("/envs").json() if e["name"] == name] == [
        "stochastic"]


def test_env_name_taken_is_409(client, server, new_name):
    name = new_name("env")
    assert make_env(client, name).status_code == 201
    before = stored_counts(server.database_url)
    body = assert_problem(make_env(client, name, n_states=9), 409)
    assert name in body["detail"]
    assert stored_counts(server.database_url) == before
    assert client.http.get(f"/envs/{name}").json()["n_states"] == 5


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"n_states": 0}, "n_states"),
        ({"n_actions": 0}, "n_actions"),
        ({"start": 5}, "body"),
        ({"goals": [5]}, "body"),
        ({"goals": [-1]}, "goals.0"),
        ({"action_names": ["only-one"]}, "body"),
        ({"horizon": 0}, "horizon"),
        ({"name": "has space"}, "name"),
        ({"name": ""}, "name"),
        ({"colour": "blue"}, "colour"),
        ({"n_states": 2**64}, "n_states"),
        ({"n_actions": 2**40}, "n_actions"),
        ({"dynamics": "slippery"}, "dynamics"),
        ({"dynamics": None}, "dynamics"),
    ],
)
def test_bad_env_is_422_and_stores_nothing(client, server, new_name, change, field):
    before = stored_counts(server.database_url)
    body = assert_problem(make_env(client, new_name("env"), **change), 422)
    assert body["errors"][0]["field"] == field
    assert stored_counts(server.database_url) == before


def test_unknown_env_is_404(client, server):
    before = stored_counts(server.database_url)
    body = assert_problem(client.http.get("/envs/no-such-env"), 404, env="no-such-env")
    assert "no-such-env" in body["detail"]
    assert_problem(
        client.http.post("/envs/no-such-env/models",
                         json={"task": "a", "algorithm": "external", "gamma": 0.5}),
        404,
    )
    assert stored_counts(server.database_url) == before


def test_model_versions_increment_per_task(client, new_name):
    env = new_name("env")
    make_env(client, env)
    a1 = make_model(client, env, "a", algorithm="q-learning", alpha=0.1, episodes=10, seed=3)
    b1 = make_model(client, env, "b")
    a2 = make_model(client, env, "a")
    assert (a1["version"], b1["version"], a2["version"]) == (1, 1, 2)
    assert a1["status"] == "training" and a1["n_edges"] == 0 and a1["revision"] == 0
    assert (a1["env"], a1["task"], a1["algorithm"]) == (env, "a", "q-learning")
    assert (a1["gamma"], a1["alpha"], a1["episodes"], a1["seed"]) == (0.9, 0.1, 10, 3)
    assert a1["sealed_at"] is None
    other = new_name("env")
    make_env(client, other)
    assert make_model(client, other, "a")["version"] == 1  # versions count per env too


def test_model_location_header(client, new_name):
    env = new_name("env")
    make_env(client, env)
    response = client.http.post(f"/envs/{env}/models",
                                json={"task": "t", "algorithm": "sarsa", "gamma": 0.0})
    assert response.status_code == 201
    assert response.headers["location"] == f"/models/{response.json()['id']}"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"algorithm": "monte-carlo"}, "algorithm"),
        ({"gamma": 1.5}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"alpha": 0.0}, "alpha"),
        ({"episodes": -1}, "episodes"),
        ({"task": "bad task"}, "task"),
        ({"extra": 1}, "extra"),
        ({"seed": 2**64}, "seed"),
    ],
)
def test_bad_model_is_422(client, server, new_name, change, field):
    env = new_name("env")
    make_env(client, env)
    before = stored_counts(server.database_url)
    body = {"task": "a", "algorithm": "external", "gamma": 0.9, **change}
    problem = assert_problem(client.http.post(f"/envs/{env}/models", json=body), 422)
    assert problem["errors"][0]["field"] == field
    assert stored_counts(server.database_url) == before


def test_get_and_list_models_with_filters(client, new_name):
    env = new_name("env")
    make_env(client, env)
    a1 = make_model(client, env, "a")
    b1 = make_model(client, env, "b")
    a2 = make_model(client, env, "a")
    edges = [{"src": 0, "action": 0, "dst": 1, "q": 1.0},
             {"src": 1, "action": 1, "dst": 4, "q": 2.0, "reward": 2.0, "visits": 5}]
    assert post_edges(client.http, a1["id"], ndjson(edges)).status_code == 200
    client.seal(a1["id"])

    got = client.get_model(a1["id"])
    assert got["n_edges"] == 2 and got["status"] == "ready" and got["env"] == env

    def ids(**params):
        response = client.http.get("/models", params={"env": env, **params})
        assert response.status_code == 200, response.text
        page = response.json()
        assert page["next_cursor"] is None
        return [m["id"] for m in page["items"]]

    assert ids() == [a1["id"], b1["id"], a2["id"]]
    assert ids(task="a") == [a1["id"], a2["id"]]
    assert ids(task="b") == [b1["id"]]
    assert ids(status="ready") == [a1["id"]]
    assert ids(status="training") == [b1["id"], a2["id"]]
    assert ids(task="a", status="training") == [a2["id"]]
    assert ids(task="nope") == []
    listed = {m["id"]: m
              for m in client.http.get("/models", params={"env": env}).json()["items"]}
    assert listed[a1["id"]]["n_edges"] == 2 and listed[b1["id"]]["n_edges"] == 0
    assert client.http.get("/models", params={"env": "no-such-env"}).json() == {
        "items": [], "next_cursor": None}
    assert_problem(client.http.get("/models", params={"status": "sealed"}), 422)


def test_seal(client, server, new_name):
    env = new_name("env")
    make_env(client, env)
    model = make_model(client, env)
    post_edges(client.http, model["id"], ndjson([{"src": 0, "action": 0, "dst": 4, "q": 1.0}]))
    before = client.get_model(model["id"])
    response = client.http.post(f"/models/{model['id']}/seal")
    assert response.status_code == 200
    sealed = response.json()
    assert sealed["status"] == "ready"
    assert datetime.fromisoformat(sealed["sealed_at"]).utcoffset() == timedelta(0)
    assert sealed["n_edges"] == 1
    assert sealed["revision"] == before["revision"] + 1

    counts = stored_counts(server.database_url)
    body = assert_problem(client.http.post(f"/models/{model['id']}/seal"), 409,
                          model=model["id"])
    assert "sealed" in body["detail"]
    assert client.get_model(model["id"]) == sealed
    assert stored_counts(server.database_url) == counts


@pytest.mark.parametrize(
    ("method", "path"),
    [("GET", "/models/987654"), ("POST", "/models/987654/seal")],
)
def test_unknown_model_is_404(client, server, method, path):
    before = stored_counts(server.database_url)
    body = assert_problem(client.http.request(method, path), 404, model=987654)
    assert "987654" in body["detail"]
    assert stored_counts(server.database_url) == before


@pytest.mark.parametrize("path", ["/models/abc", f"/models/{2**64}", "/models/0"])
def test_bad_model_id_is_422(client, path):
    assert_problem(client.http.get(path), 422)


def test_unknown_route_is_problem(client):
    assert_problem(client.http.get("/no/such/route"), 404)
    assert_problem(client.http.delete("/envs"), 405)


def test_client_raises_api_error(client):
    with pytest.raises(ApiError) as info:
        client.get_model(987655)
    assert info.value.status == 404
    assert info.value.problem["status"] == 404


def test_ready_is_a_503_while_the_database_does_not_answer(tmp_path):
    # a SQLite file in a directory that does not exist: every connection fails
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'gone' / 'qstore.db'}"))
    web = TestClient(app)
    assert web.get("/health").status_code == 200  # liveness does not touch the database
    response = web.get("/ready")
    assert_problem(response, 503)
    assert response.headers["Retry-After"] == "1"
    app.state.engine.dispose()
