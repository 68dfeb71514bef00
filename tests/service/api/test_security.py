"""Bearer tokens: with ``QSTORE_API_TOKEN`` every write needs it; with ``QSTORE_READ_TOKEN``
reads need it (or the API token); refusals are 401 problems with ``WWW-Authenticate``."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from app.cli import main as cli
from app.sdk.client import ApiError, Client
from tests.helpers import Server, assert_problem, ndjson, stored_counts, unique_name
from tests.service.api.store_helpers import server_with

READ = "read-secret"


@pytest.fixture(scope="module")
def guarded(databases) -> Iterator[Server]:
    """A server whose writes need the API token; reads are open."""
    with server_with(databases, api_token="write-secret") as server:
        yield server


@pytest.fixture(scope="module")
def private(databases) -> Iterator[Server]:
    """A server whose reads need the read token (or the API token) too."""
    with server_with(databases, api_token="write-secret", read_token=READ) as server:
        yield server


def auth(token: str | None) -> dict[str, str]:
    return {} if token is None else {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def model(guarded) -> int:
    """A model in training on the guarded server (made with the token)."""
    with Client(guarded.base_url, token="write-secret") as c:
        env = unique_name("sec")
        c.http.post("/envs", json={"name": env, "n_states": 3, "n_actions": 1, "goals": [2]})
        r = c.http.post(f"/envs/{env}/models",
                        json={"task": "t", "algorithm": "external", "gamma": 0.5})
        assert r.status_code == 201, r.text
        return int(r.json()["id"])


def writes(model: int) -> list[tuple[str, str, dict[str, object]]]:
    edge = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 1.0}])
    return [
        ("POST", "/envs", {"json": {"name": unique_name("sec"), "n_states": 2, "n_actions": 1}}),
        ("POST", "/envs/any/models", {"json": {"task": "t", "algorithm": "external",
                                               "gamma": 0.5}}),
        ("POST", f"/models/{model}/edges", {"content": edge,
                                            "headers": {"Content-Type": "application/x-ndjson"}}),
        ("PUT", f"/models/{model}/qtable", {"json": {"q": [[1.0]] * 3}}),
        ("POST", f"/models/{model}/seal", {}),
        ("PUT", f"/models/{model}/aliases/champion", {}),
        ("DELETE", f"/models/{model}", {}),
        ("DELETE", "/envs/any/aliases/t/champion", {}),
    ]


@pytest.mark.parametrize("index", range(8))
@pytest.mark.parametrize(
    ("header", "error"),
    [(None, None), ("Bearer wrong", "invalid_token"), ("Bearer", "invalid_token")],
)
def test_writes_without_the_token_are_401_and_change_nothing(guarded, model, index, header,
                                                             error):
    method, path, kwargs = writes(model)[index]
    before = stored_counts(guarded.database_url)
    headers = {**kwargs.pop("headers", {}),  # type: ignore[dict-item]
               **({} if header is None else {"Authorization": header})}
    response = httpx.request(method, guarded.base_url + path, headers=headers,
                             **kwargs)  # type: ignore[arg-type]
    problem = assert_problem(response, 401)
    assert "write" in problem["detail"]
    challenge = response.headers["www-authenticate"]
    assert challenge.startswith("Bearer")
    assert ('error="invalid_token"' in challenge) == (error is not None)
    assert stored_counts(guarded.database_url) == before
    with Client(guarded.base_url, retries=0) as c:
        assert c.get_model(model)["status"] == "training"


def test_other_schemes_and_the_read_token_do_not_write(guarded):
    body = {"name": unique_name("sec"), "n_states": 2, "n_actions": 1}
    for header in ("Basic d3JpdGUtc2VjcmV0", "write-secret", "bearer wrong"):
        response = httpx.post(f"{guarded.base_url}/envs", json=body,
                              headers={"Authorization": header})
        assert_problem(response, 401)
    ok = httpx.post(f"{guarded.base_url}/envs", json=body,
                    headers={"Authorization": "bearer write-secret"})  # the scheme is any case
    assert ok.status_code == 201, ok.text


def test_reads_and_compose_stay_open(guarded, model):
    for path in ("/health", "/ready", "/envs", "/models", f"/models/{model}",
                 f"/models/{model}/edges", "/openapi.json"):
        assert httpx.get(guarded.base_url + path).status_code == 200, path
    # compose changes nothing: a read (here a 404 for the env, not a 401)
    response = httpx.post(f"{guarded.base_url}/compose",
                          json={"env": "no-such-env", "terms": [{"model": model}]})
    assert_problem(response, 404)


def test_the_client_and_worker_send_the_token(guarded, monkeypatch, capsys):
    with Client(guarded.base_url, retries=0, token="write-secret") as c:
        env = unique_name("sec")
        assert c.http.post("/envs", json={"name": env, "n_states": 2, "n_actions": 1,
                                          "goals": [1]}).status_code == 201
    grid = ["--size", "3", "--episodes", "30", "--task", "path", "--no-progress",
            "--server", guarded.base_url]
    with pytest.raises(ApiError) as info:
        cli(["train", *grid])
    assert info.value.status == 401
    cli(["train", *grid, "--token", "write-secret", "--json"])
    trained = capsys.readouterr().out
    assert '"status": "ready"' in trained
    monkeypatch.setenv("QSTORE_API_TOKEN", "write-secret")
    cli(["train", *grid, "--json"])  # the token from the environment
    assert '"status": "ready"' in capsys.readouterr().out


def test_reads_need_the_read_or_api_token_when_set(private):
    base = private.base_url
    for token in (None, "wrong", "write-secret-no"):
        response = httpx.get(f"{base}/envs", headers=auth(token))
        problem = assert_problem(response, 401)
        assert "read" in problem["detail"]
        assert response.headers["www-authenticate"].startswith("Bearer")
        assert_problem(httpx.post(f"{base}/compose", headers=auth(token),
                                  json={"env": "x", "terms": [{"model": 1}]}), 401)
    for token in (READ, "write-secret"):
        assert httpx.get(f"{base}/envs", headers=auth(token)).status_code == 200
        assert_problem(httpx.post(f"{base}/compose", headers=auth(token),
                                  json={"env": "x", "terms": [{"model": 1}]}), 404)
    # liveness, the docs and the console's pages (which hold no data) stay open
    for path in ("/health", "/ready", "/openapi.json", "/docs", "/redoc",
                 "/docs/assets/swagger-ui-bundle.js", "/docs/assets/redoc.standalone.js",
                 "/ui", "/ui/envs/x", "/ui/envs/x/front", "/ui/static/console.js"):
        assert httpx.get(base + path).status_code == 200, path


def test_the_read_token_does_not_write(private):
    before = stored_counts(private.database_url)
    body = {"name": unique_name("sec"), "n_states": 2, "n_actions": 1}
    problem = assert_problem(httpx.post(f"{private.base_url}/envs", json=body,
                                        headers=auth(READ)), 401)
    assert "write" in problem["detail"]
    assert stored_counts(private.database_url) == before
    assert httpx.post(f"{private.base_url}/envs", json=body,
                      headers=auth("write-secret")).status_code == 201


def test_cli_reads_with_the_read_token(private, monkeypatch, capsys):
    with pytest.raises(SystemExit):
        cli(["models", "--server", private.base_url, "--json"])
    assert '"status": 401' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["models", "--server", private.base_url])
    assert capsys.readouterr().err.startswith("qstore models: Unauthorized (401): a read needs")
    cli(["models", "--server", private.base_url, "--token", READ])
    assert capsys.readouterr().out.startswith("id")
    monkeypatch.setenv("QSTORE_READ_TOKEN", READ)
    cli(["models", "--server", private.base_url])
    assert capsys.readouterr().out.startswith("id")
    with pytest.raises(SystemExit):
        cli(["compose", "--server", private.base_url, "--env", "x", "--term", "path@latest"])
    assert "Not found (404)" in capsys.readouterr().err  # through the guard, to the env


def test_a_read_token_alone_guards_writes_too(databases):
    with server_with(databases, read_token=READ) as server:
        body = {"name": unique_name("sec"), "n_states": 2, "n_actions": 1}
        assert_problem(httpx.post(f"{server.base_url}/envs", json=body), 401)
        assert httpx.post(f"{server.base_url}/envs", json=body,
                          headers=auth(READ)).status_code == 201
        assert_problem(httpx.get(f"{server.base_url}/envs"), 401)
