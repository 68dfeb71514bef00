"""Slow clients leave the store to everyone else: bodies are received before a connection is
taken, every body has an idle and a total deadline, and a pool that runs dry is a 503."""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlsplit

import httpx
import pytest
from fastapi.testclient import TestClient

from app.service.config import Settings
from app.service.main import create_app
from app.service.store.db import upgrade
from tests.helpers import NDJSON, assert_problem, eventually, ndjson, post_edges, stored_edges
from tests.service.api.store_helpers import new_model, register, server_with

SLOW_CLIENTS = 24
"""As many as the server's pool holds (8 + 16 overflow): each would have held one."""


@contextmanager
def slow_ingests(base_url: str, model: int, n: int) -> Iterator[list[socket.socket]]:
    """``n`` chunked ingests that sent their headers and one byte of body, then went quiet."""
    address = urlsplit(base_url)
    socks = []
    try:
        for _ in range(n):
            sock = socket.create_connection((address.hostname, address.port), timeout=10)
            socks.append(sock)
            sock.sendall(f"POST /models/{model}/edges HTTP/1.1\r\nHost: {address.netloc}\r\n"
                         f"Content-Type: {NDJSON}\r\nTransfer-Encoding: chunked\r\n\r\n"
                         "1\r\n{\r\n".encode())
        yield socks
    finally:
        for sock in socks:
            sock.close()


def line(src: int, dst: int, q: float = 1.0) -> dict[str, object]:
    return {"src": src, "action": 0, "dst": dst, "q": q, "reward": q}


def test_slow_bodies_leave_the_store_to_other_clients(server, client, new_name):
    http = client.http
    env = new_name("slow")
    register(http, env, n_states=3, n_actions=1, goals=[2])
    sealed = new_model(http, env)["id"]
    assert post_edges(http, sealed, ndjson([line(0, 1), line(1, 2)])).status_code == 200
    client.seal(sealed)
    other = new_model(http, env, task="other")["id"]
    target = new_model(http, env, task="target")["id"]
    with slow_ingests(server.base_url, target, SLOW_CLIENTS):
        time.sleep(0.5)  # every slow request has reached its route by now
        t0 = time.monotonic()
        composed = http.post("/compose", json={"env": env, "terms": [{"model": sealed}]})
        compose_s = time.monotonic() - t0
        t0 = time.monotonic()
        ingested = post_edges(http, other, ndjson([line(0, 1)]))
        ingest_s = time.monotonic() - t0
    assert composed.status_code == 200, composed.text
    assert [s["next_state"] for s in composed.json()["path"]] == [1, 2]
    assert ingested.status_code == 200, ingested.text
    assert compose_s < 1.0 and ingest_s < 1.0, (compose_s, ingest_s)
    assert stored_edges(server.database_url, other) == [(0, 0, 1, 1.0, 1.0, 0)]
    # the slow clients went away mid-body: nothing of theirs is stored
    assert eventually(lambda: client.get_model(target)["revision"] == 0)
    assert stored_edges(server.database_url, target) == []


@pytest.fixture(scope="module")
def deadline_server(databases):
    with server_with(databases, body_timeout=1.5, ingest_idle_timeout=30) as srv:
        yield srv


def trickle(base_url: str, head: str, pieces: list[bytes], every: float) -> tuple[str, float]:
    """Send ``head`` then one piece every ``every`` seconds until the server answers; the
    answer and how long it took."""
    address = urlsplit(base_url)
    with socket.create_connection((address.hostname, address.port), timeout=10) as sock:
        t0 = time.monotonic()
        sock.sendall(head.replace("HOST", address.netloc).encode())
        sock.settimeout(every)
        for piece in pieces:
            try:
                sock.sendall(piece)
                first = sock.recv(65536)
            except TimeoutError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                break
            return _rest(sock, first), time.monotonic() - t0
        return _rest(sock, b""), time.monotonic() - t0


def _rest(sock: socket.socket, reply: bytes) -> str:
    """The whole answer: the server closes the connection after it."""
    sock.settimeout(10)
    with contextlib.suppress(ConnectionResetError):  # the unread rest of the body: a reset
        while chunk := sock.recv(65536):
            reply += chunk
    return reply.decode()


def test_an_ingest_body_that_trickles_past_the_total_deadline_is_a_408(deadline_server):
    srv = deadline_server
    with httpx.Client(base_url=srv.base_url, timeout=30) as http:
        register(http, "trickle", n_states=100, n_actions=1, goals=[99])
        model = new_model(http, "trickle")["id"]
    body = ndjson(line(i, i + 1) for i in range(50))
    pieces = [b"%x\r\n%s\r\n" % (len(body[i:i + 20]), body[i:i + 20])
              for i in range(0, len(body), 20)]
    head = (f"POST /models/{model}/edges HTTP/1.1\r\nHost: HOST\r\nContent-Type: {NDJSON}\r\n"
            "Transfer-Encoding: chunked\r\n\r\n")
    reply, took = trickle(srv.base_url, head, pieces, every=0.2)
    assert reply.startswith("HTTP/1.1 408"), reply[:300]
    assert "application/problem+json" in reply and '"limit":"body_timeout"' in reply
    assert 1.4 < took < 5.0, took
    assert stored_edges(srv.database_url, model) == []


def test_a_json_body_that_trickles_past_the_total_deadline_is_a_408(deadline_server):
    body = b'{"name": "never", "n_states": 4, "n_actions": 1, "goals": [3]}'
    head = ("POST /envs HTTP/1.1\r\nHost: HOST\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n")
    pieces = [body[i:i + 2] for i in range(0, len(body), 2)]
    reply, took = trickle(deadline_server.base_url, head, pieces, every=0.2)
    assert reply.startswith("HTTP/1.1 408"), reply[:300]
    assert 1.4 < took < 5.0, took
    assert "application/problem+json" in reply and "body_timeout" in reply
    with httpx.Client(base_url=deadline_server.base_url) as http:
        assert http.get("/envs/never").status_code == 404


def test_no_free_connection_is_a_503_with_retry_after(databases):
    url = databases.new("pool")
    upgrade(url)
    app = create_app(Settings(database_url=url, db_pool_size=1, db_max_overflow=0,
                              db_pool_timeout=0.3))
    web = TestClient(app)
    held = app.state.engine.connect()  # the pool's one connection, taken
    try:
        t0 = time.monotonic()
        response = web.get("/envs")
        assert time.monotonic() - t0 < 5.0
        assert_problem(response, 503, limit="db_pool_timeout")
        assert response.headers["Retry-After"] == "1"
    finally:
        held.close()
    assert web.get("/envs").status_code == 200
    app.state.engine.dispose()
