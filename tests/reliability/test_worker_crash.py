"""A worker of ``qstore serve --workers 2`` killed with SIGKILL in the middle of a request:
the next request is answered, a new worker takes the dead one's place, and the supervisor's
log names the request that was in flight when it died."""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path

import httpx
import pytest

from app.service.inflight import read_notes
from tests.helpers import ServerProcess, eventually

pytestmark = pytest.mark.slow


def children(pid: int) -> set[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return {int(p) for p in path.read_text().split()}


def holder_of(notes: Path, request: str) -> int | None:
    """The worker whose notes hold ``request`` in flight."""
    for path in notes.iterdir():
        if any(request in note for note in read_notes(path)):
            return int(path.name)
    return None


def test_a_killed_worker_is_replaced_and_its_request_logged(tmp_path):
    notes, log = tmp_path / "inflight", tmp_path / "server.log"
    env = {"QSTORE_INFLIGHT_DIR": str(notes), "QSTORE_INGEST_IDLE_TIMEOUT": "120"}
    with ServerProcess(f"sqlite:///{tmp_path / 'q.db'}", workers=2, env=env, log=log) as server:
        supervisor = server.proc.pid  # type: ignore[union-attr]
        workers = children(supervisor)
        assert len(workers) >= 2
        # a request that stays in flight: its body never comes
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=30)
        sock.sendall(b"POST /envs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 100\r\n\r\n{")
        assert eventually(lambda: holder_of(notes, "POST /envs") is not None, timeout=10)
        victim = holder_of(notes, "POST /envs")
        assert victim in workers
        os.kill(victim, signal.SIGKILL)  # type: ignore[arg-type]
        with sock:
            assert sock.recv(65536) == b""  # the request died with its worker
        # the next request is answered, and the dead worker is replaced
        with httpx.Client(base_url=server.base_url, timeout=30) as http:
            assert http.get("/envs").status_code == 200
        assert eventually(lambda: victim not in children(supervisor)
                          and len(children(supervisor)) == len(workers), timeout=60)
        replacement = (children(supervisor) - workers).pop()
        assert eventually(lambda: f"worker {victim} died" in log.read_text(), timeout=10)
        logged = log.read_text()
        assert f"worker {victim} died (exit code -9) with 1 request(s) in flight" in logged
        assert "POST /envs from 127.0.0.1" in logged
        # the replacement serves: every worker answers while the other is busy
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if httpx.get(f"{server.base_url}/health", timeout=30).status_code == 200 and \
                    (notes / str(replacement)).exists():
                break
            time.sleep(0.2)
        assert (notes / str(replacement)).exists(), "the new worker never took a request"
