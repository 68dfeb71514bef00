"""Inputs refused alike on SQLite and PostgreSQL, with no coercion, always as problems: names
that are their own URL, strict JSON types, text the databases store differently, uvicorn's
own 400s, and the ``Allow`` of a 405."""

from __future__ import annotations

import base64
import json
import socket
from urllib.parse import urlsplit

import pytest

from tests.helpers import PROBLEM, assert_problem, stored_counts
from tests.service.api.store_helpers import new_model, register


def test_a_unicode_name_is_refused_before_anything_is_stored(client, server):
    before = stored_counts(server.database_url)
    response = client.http.post("/envs", json={"name": "u٣x", "n_states": 2, "n_actions": 1})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"] == "name"
    assert stored_counts(server.database_url) == before
    assert client.http.post("/envs", json={"name": "u٣x", "n_states": 2,
                                           "n_actions": 1}).status_code == 422  # not a 409


def test_a_created_env_is_at_its_location(client, new_name):
    name = new_name("Loc_1.a")
    response = client.http.post("/envs", json={"name": name, "n_states": 2, "n_actions": 1})
    assert response.status_code == 201
    assert response.headers["Location"] == f"/envs/{name}"
    assert client.http.get(response.headers["Location"]).json()["name"] == name


ENV = {"n_states": 4, "n_actions": 1, "goals": [3]}
MODEL = {"task": "t", "algorithm": "external", "gamma": 0.9}


@pytest.mark.parametrize(("field", "value"), [
    ("n_states", "4"), ("n_states", True), ("n_states", 4.0), ("start", False),
    ("horizon", "12"), ("goals", [True]), ("goals", ["3"]), ("n_actions", 1.0),
])
def test_env_fields_are_not_coerced(client, server, new_name, field, value):
    before = stored_counts(server.database_url)
    response = client.http.post("/envs", json={"name": new_name("strict"), **ENV,
                                               field: value})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"].split(".")[0] == field
    assert stored_counts(server.database_url) == before


@pytest.mark.parametrize(("field", "value"), [
    ("seed", False), ("gamma", True), ("episodes", "12"), ("alpha", True), ("episodes", 12.0),
    ("seed", "1"),
])
def test_model_fields_are_not_coerced(client, server, new_name, field, value):
    env = new_name("strict")
    register(client.http, env, **ENV)
    before = stored_counts(server.database_url)
    response = client.http.post(f"/envs/{env}/models", json={**MODEL, field: value})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"] == field
    assert stored_counts(server.database_url) == before


def test_an_integer_is_still_a_valid_float(client, new_name):
    env = new_name("strict")
    register(client.http, env, **ENV)
    assert new_model(client.http, env, gamma=1)["gamma"] == 1.0


@pytest.mark.parametrize(("field", "value"), [
    ("gamma", True), ("start", "0"), ("horizon", False), ("k", True), ("terms", [{"model": True}]),
    ("terms", [{"model": 1, "weight": True}]), ("terms", [{"model": "1"}]),
])
def test_compose_fields_are_not_coerced(client, new_name, field, value):
    env = new_name("strict")
    register(client.http, env, **ENV)
    body = {"env": env, "terms": [{"model": 1}], field: value}
    assert_problem(client.http.post("/compose", json=body), 422)


# -- the same refusal on both databases ---------------------------------------------------------


@pytest.mark.parametrize("kind", ["k" * 51, "gr\x00id"])
def test_a_kind_postgresql_cannot_store_is_refused_on_both(client, server, new_name, kind):
    before = stored_counts(server.database_url)
    response = client.http.post("/envs", json={"name": new_name("kind"), **ENV, "kind": kind})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"] == "kind"
    assert stored_counts(server.database_url) == before


@pytest.mark.parametrize("path", ["/envs/a%00b", "/models?env=a%00b", "/models?task=x%00",
                                  "/envs/a%00b/aliases", "/envs/a%00b/subgraph"])
def test_text_with_a_nul_is_refused_on_both(client, path):
    body = assert_problem(client.http.get(path), 422)
    assert "NUL" in body["detail"]


def test_a_compose_env_with_a_nul_is_refused_on_both(client):
    body = {"env": "a\x00b", "terms": [{"model": 1}]}
    assert_problem(client.http.post("/compose", json=body), 422)


@pytest.mark.parametrize("key", [2**63, 2**64 + 5, -2])
def test_a_cursor_past_the_id_range_is_refused_on_both(client, key):
    cursor = base64.urlsafe_b64encode(json.dumps({"m": [key]}).encode()).rstrip(b"=").decode()
    assert_problem(client.http.get("/models", params={"cursor": cursor}), 422, field="cursor")


# -- problems from every layer ------------------------------------------------------------------


def test_a_405_says_what_is_allowed(client):
    response = client.http.delete("/envs")
    assert_problem(response, 405)
    assert {m.strip() for m in response.headers["Allow"].split(",")} >= {"GET", "POST"}
    response = client.http.put("/models/1/seal")
    assert_problem(response, 405)
    assert "POST" in response.headers["Allow"]


def test_a_body_that_is_not_json_names_where(client):
    response = client.http.post("/envs", content=b'{"name": oops}',
                                headers={"Content-Type": "application/json"})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"] == "body" and "not valid JSON" in body["detail"]


def _raw(base_url: str, request: bytes) -> bytes:
    address = urlsplit(base_url)
    with socket.create_connection((address.hostname, address.port), timeout=10) as sock:
        sock.sendall(request)
        reply = b""
        while chunk := sock.recv(65536):
            reply += chunk
    return reply


@pytest.mark.parametrize("request_bytes", [
    # Content-Length beside Transfer-Encoding: request smuggling, refused by the parser
    b"POST /envs HTTP/1.1\r\nHost: x\r\nContent-Length: 4\r\nTransfer-Encoding: chunked\r\n"
    b"\r\n0\r\n\r\n",
    b"GET /envs HTTP/1.1\r\nHost: x\r\nBad Header\r\n\r\n",
], ids=["content-length-and-chunked", "malformed-header"])
def test_uvicorns_own_400_is_a_problem(server, request_bytes):
    reply = _raw(server.base_url, request_bytes)
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 400"), reply[:300]
    assert f"content-type: {PROBLEM}".encode() in head.lower()
    problem = json.loads(body)
    assert problem["status"] == 400 and "not valid HTTP/1.1" in problem["detail"]
