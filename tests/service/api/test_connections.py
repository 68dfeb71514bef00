"""Connections bounded in and out, on a real server on loopback: heads that never end are
closed, heads too large refused as problems without the server growing, the open connections
kept below the file descriptors with ``/health`` still answered, and a response nobody reads
dropped. None of this touches the database: one SQLite server serves the module."""

from __future__ import annotations

import json
import resource
import selectors
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.helpers import ServerProcess, assert_problem

HEADER_TIMEOUT = 3.0
HALF_HEADERS = 2_000
PROBLEM = b"application/problem+json"


@pytest.fixture(scope="module", autouse=True)
def enough_files() -> None:
    """Room for this module's sockets on both ends (the server inherits the limit)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 3 * HALF_HEADERS + 1_024
    if soft < want:
        if hard != resource.RLIM_INFINITY and hard < want:
            pytest.skip(f"ulimit -n is {hard}; these tests need {want} file descriptors")
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    db = tmp_path_factory.mktemp("connections") / "qstore.db"
    env = {"QSTORE_HEADER_TIMEOUT": str(HEADER_TIMEOUT), "QSTORE_WRITE_TIMEOUT": "1"}
    with ServerProcess(f"sqlite:///{db}", env=env) as running:
        yield running


def connect(server: ServerProcess) -> socket.socket:
    return socket.create_connection(("127.0.0.1", server.port), timeout=10)


def reply_to(sock: socket.socket) -> bytes:
    reply = b""
    try:
        while chunk := sock.recv(65536):
            reply += chunk
    except ConnectionResetError:
        pass
    return reply


def problem_of(reply: bytes, status: int) -> dict[str, object]:
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(f"HTTP/1.1 {status} ".encode()), reply[:300]
    assert b"content-type: " + PROBLEM in head.lower()
    problem: dict[str, object] = json.loads(body)
    assert problem["status"] == status
    return problem


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def health_times(base_url: str, stop: threading.Event, times: list[float]) -> None:
    with httpx.Client(base_url=base_url, timeout=30) as http:
        while not stop.is_set():
            t0 = time.monotonic()
            assert http.get("/health").status_code == 200
            times.append(time.monotonic() - t0)
            time.sleep(0.02)


def test_half_sent_heads_are_closed_while_health_answers(server):
    socks = [connect(server) for _ in range(HALF_HEADERS)]
    sent = time.monotonic()
    for sock in socks:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\nX-Half: ")
    stop, times = threading.Event(), []
    prober = threading.Thread(target=health_times, args=(server.base_url, stop, times))
    prober.start()
    closed: dict[socket.socket, float] = {}
    selector = selectors.DefaultSelector()
    for sock in socks:
        sock.setblocking(False)
        selector.register(sock, selectors.EVENT_READ)
    try:
        while len(closed) < len(socks) and time.monotonic() - sent < 30:
            for key, _ in selector.select(timeout=1):
                sock = key.fileobj
                try:
                    data = sock.recv(65536)  # type: ignore[union-attr]
                except ConnectionResetError:
                    data = b""
                if not data:
                    closed[sock] = time.monotonic() - sent  # type: ignore[index]
                    selector.unregister(sock)
    finally:
        stop.set()
        prober.join()
        selector.close()
        for sock in socks:
            sock.close()
    assert len(closed) == HALF_HEADERS, f"{HALF_HEADERS - len(closed)} still open after 30 s"
    assert min(closed.values()) >= HEADER_TIMEOUT - 0.5  # closed by the timeout, not at once
    assert times and max(times) < 2.0, max(times)


def test_a_head_that_never_arrives_gets_a_408_problem(server):
    with connect(server) as sock:
        sock.sendall(b"GET /hea")
        t0 = time.monotonic()
        reply = reply_to(sock)
    assert HEADER_TIMEOUT - 0.5 < time.monotonic() - t0 < HEADER_TIMEOUT + 5
    assert problem_of(reply, 408)["limit"] == "header_timeout"


def test_a_64_mb_header_is_refused_without_the_server_growing(server):
    pid = server.proc.pid  # type: ignore[union-attr]
    before = rss_mb(pid)
    peak = before
    chunk = b"a" * (1 << 20)
    with connect(server) as sock:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\nX-Big: ")
        sock.setblocking(False)
        sent = 0
        with selectors.DefaultSelector() as selector:
            selector.register(sock, selectors.EVENT_READ | selectors.EVENT_WRITE)
            # send the 64 MB as a client would, until the server answers
            while sent < 64 * len(chunk):
                events = selector.select(timeout=10)
                if any(mask & selectors.EVENT_READ for _, mask in events):
                    break
                try:
                    sent += sock.send(chunk)
                except BlockingIOError:
                    continue
                except (BrokenPipeError, ConnectionResetError):
                    break
                peak = max(peak, rss_mb(pid))
        sock.setblocking(True)
        reply = reply_to(sock)
    assert problem_of(reply, 431)["limit"] == "max_header_bytes"  # counted before it ends
    assert max(peak, rss_mb(pid)) - before < 100
    assert httpx.get(f"{server.base_url}/health").status_code == 200


@pytest.mark.parametrize(("request_bytes", "status", "limit"), [
    (b"GET /envs?q=" + b"a" * 100_000 + b" HTTP/1.1\r\nHost: x\r\n\r\n", 414,
     "max_header_line_bytes"),
    (b"GET /envs HTTP/1.1\r\nHost: x\r\nX-Long: " + b"a" * 20_000 + b"\r\n\r\n", 431,
     "max_header_line_bytes"),
    (b"GET /envs HTTP/1.1\r\nHost: x\r\n" + b"X-Many: 0123456789\r\n" * 5_000 + b"\r\n", 431,
     "max_header_bytes"),
], ids=["100-kB-url", "20-kB-header", "5000-headers"])
def test_heads_past_their_limits_are_problems(server, request_bytes, status, limit):
    with connect(server) as sock:
        sock.sendall(request_bytes)
        assert problem_of(reply_to(sock), status)["limit"] == limit


def test_a_body_in_the_same_packet_as_the_head_is_not_counted_as_head(server):
    body = b"x" * 200_000  # past max_header_bytes, in the head's first segments
    request = (b"POST /envs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n"
               b"Content-Type: application/json\r\n"
               b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)
    with connect(server) as sock:
        sock.sendall(request)
        head = reply_to(sock).partition(b"\r\n\r\n")[0]
    assert head.startswith(b"HTTP/1.1 422 "), head  # read as the route's (invalid JSON) body


def test_a_websocket_upgrade_is_a_problem(server):
    response = httpx.get(f"{server.base_url}/models", headers={
        "Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
    assert_problem(response, 400, field="upgrade")


def test_a_response_nobody_reads_is_dropped(server):
    """Pipelined requests for responses far larger than the socket buffers, from a client that
    reads none of them: the server drops the connection after write_timeout (1 s here) with
    most of them unsent, instead of holding them for as long as the client stays."""
    with httpx.Client(base_url=server.base_url, timeout=30) as http:
        name = f"wide-{time.monotonic_ns()}"
        assert http.post("/envs", json={"name": name, "n_states": 10_001, "n_actions": 1,
                                        "goals": [10_000]}).status_code == 201
        model = http.post(f"/envs/{name}/models", json={"task": "t", "algorithm": "external",
                                                        "gamma": 0.9}).json()["id"]
        lines = "".join(f'{{"src":{s},"action":0,"dst":{s + 1},"q":{s}.5,"reward":1.0}}\n'
                        for s in range(10_000))
        posted = http.post(f"/models/{model}/edges", content=lines,
                           headers={"Content-Type": "application/x-ndjson"})
        assert posted.status_code == 200, posted.text
    page = f"GET /models/{model}/edges?limit=10000 HTTP/1.1\r\nHost: x\r\n\r\n".encode()
    asked = 40  # 40 × 0.7 MB, past what the kernel buffers for one socket
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", server.port))
    with sock:
        sock.sendall(page * asked)
        time.sleep(5)  # write_timeout and a few of its checks
        sock.settimeout(10)
        got = reply_to(sock)
    answered = got.count(b"HTTP/1.1 200 ")
    assert 1 <= answered < asked, answered


def test_past_the_connection_limit_idle_ones_make_room_and_health_answers(tmp_path):
    env = {"QSTORE_MAX_CONNECTIONS": "8", "QSTORE_INGEST_IDLE_TIMEOUT": "30"}
    with ServerProcess(f"sqlite:///{tmp_path / 'q.db'}", env=env) as small:
        idle = [connect(small) for _ in range(8)]
        for sock in idle:
            sock.sendall(b"GET /he")
        time.sleep(0.3)
        # a newcomer closes the oldest idle connection instead of being refused
        with httpx.Client(base_url=small.base_url) as http:
            assert http.get("/envs").status_code == 200
        idle[0].settimeout(5)
        assert reply_to(idle[0]) == b""
        # eight requests in flight (bodies that never come): no connection is idle
        busy = [connect(small) for _ in range(8)]
        for sock in busy:
            sock.sendall(b"POST /envs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                         b"\r\nContent-Length: 100\r\n\r\n{")
        time.sleep(0.5)
        with httpx.Client(base_url=small.base_url) as http:
            refused = http.get("/envs")
            assert_problem(refused, 503, limit="max_connections")
            assert refused.headers["Retry-After"] == "1"
        for path in ("/health", "/ready"):
            assert httpx.get(f"{small.base_url}{path}").status_code == 200
        for sock in idle + busy:
            sock.close()
