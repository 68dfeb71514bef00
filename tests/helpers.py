"""Helpers for tests that talk to a live server: unique names, NDJSON bodies, stored counts."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy.engine import make_url

NDJSON = "application/x-ndjson"
PROBLEM = "application/problem+json"
TABLES = ("envs", "models", "edges")


@dataclass(frozen=True)
class Server:
    base_url: str
    database_url: str


def unique_name(prefix: str = "env") -> str:
    """A name no other test uses (the session's server is shared)."""
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def sqlite_path(database_url: str) -> str:
    """The file of a ``sqlite:///path`` URL."""
    if not database_url.startswith("sqlite"):
        raise ValueError(f"not a SQLite URL: {database_url}")
    return database_url.split("///", 1)[1]


def is_sqlite(database_url: str) -> bool:
    return database_url.startswith("sqlite")


def kind_of(database_url: str) -> str:
    """``sqlite`` or ``postgresql``: the dialect name the server reports in ``/health``."""
    return "sqlite" if is_sqlite(database_url) else make_url(database_url).get_backend_name()


def libpq_url(database_url: str) -> str:
    """The ``postgresql://`` conninfo that psycopg itself takes, of a SQLAlchemy URL."""
    url = make_url(database_url).set(drivername="postgresql")
    return url.render_as_string(hide_password=False)


def query(database_url: str, sql: str, params: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Rows of one query, straight from the database (not via the API nor SQLAlchemy);
    ``sql`` uses ``?`` placeholders on both databases."""
    if is_sqlite(database_url):
        con = sqlite3.connect(sqlite_path(database_url), timeout=30)
        try:
            return con.execute(sql, params).fetchall()
        finally:
            con.close()
    import psycopg

    with psycopg.connect(libpq_url(database_url)) as pg:
        return [tuple(r) for r in pg.execute(sql.replace("?", "%s"), params).fetchall()]


def stored_counts(database_url: str) -> dict[str, int]:
    """Rows in envs, models and edges, read from the database itself (not via the API)."""
    sql = " UNION ALL ".join(f"SELECT '{t}', count(*) FROM {t}" for t in TABLES)
    return {t: int(n) for t, n in query(database_url, sql)}


def stored_edges(database_url: str, model_id: int) -> list[tuple[Any, ...]]:
    """``(src, action, dst, q, reward, visits)`` of a model, ordered, straight from the
    database."""
    return query(
        database_url,
        "SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = ?"
        " ORDER BY src, action, dst", (model_id,),
    )


def ndjson(edges: Iterable[Mapping[str, Any]]) -> bytes:
    return b"".join(json.dumps(dict(e)).encode() + b"\n" for e in edges)


def post_edges(
    http: httpx.Client, model_id: int, body: bytes | Iterable[bytes],
    content_type: str = NDJSON,
) -> httpx.Response:
    return http.post(f"/models/{model_id}/edges", content=body,
                     headers={"Content-Type": content_type})


def assert_problem(response: httpx.Response, status: int, **fields: Any) -> dict[str, Any]:
    """The response is an RFC 9457 problem with this status (and these extension members)."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].split(";")[0] == PROBLEM
    body: dict[str, Any] = response.json()
    for key in ("type", "title", "status", "detail"):
        assert key in body, body
    assert body["status"] == status
    assert isinstance(body["detail"], str) and body["detail"]
    for key, value in fields.items():
        assert body.get(key) == value, (key, body)
    return body


def eventually(check: Callable[[], bool], timeout: float = 3.0, every: float = 0.05) -> bool:
    """Poll ``check`` until it holds or ``timeout`` passes; returns its last answer."""
    deadline = time.monotonic() + timeout
    while True:
        if check():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(every)


class ServerProcess:
    """One ``qstore serve`` child process that a test may stop, ``kill -9`` and start again
    on the same database and port (``app.sdk.server_process.running_server`` only runs one)."""

    def __init__(self, database_url: str, port: int | None = None, workers: int = 1,
                 env: Mapping[str, str] | None = None, log: Path | None = None) -> None:
        from app.sdk.server_process import free_port

        self.database_url = database_url
        self.port = port or free_port()
        self.workers = workers
        self.env = dict(env or {})
        self.log = log
        """Where the server's stderr goes (its log); nowhere when ``None``."""
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 180.0) -> ServerProcess:
        """Start it and wait until its kernels are compiled (``/ready`` says ``ok``), as a
        test that measures its memory or its latency needs: the compile runs in the
        background after a start (:func:`app.service.main.lifespan`)."""
        from app.sdk.client import wait_until_up

        cmd = [sys.executable, "-m", "app.cli", "serve", "--database-url", self.database_url,
               "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning",
               "--workers", str(self.workers)]
        # its own process group: uvicorn's worker processes go down with it
        with contextlib.ExitStack() as files:
            err = files.enter_context(open(self.log, "ab")) if self.log else subprocess.DEVNULL
            self.proc = subprocess.Popen(cmd, env={**os.environ, **self.env},
                                         stdout=subprocess.DEVNULL, stderr=err,
                                         start_new_session=True)
        try:
            wait_until_up(self.base_url, timeout=timeout, warm=True)
        except BaseException:
            self.kill()
            raise
        return self

    def kill(self) -> None:
        """``kill -9`` of the server (and of its worker processes, if any)."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc = None

    def stop(self) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.kill()
        self.proc = None

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def fold_bodies(bodies: Iterable[bytes]) -> list[tuple[Any, ...]]:
    """The edges a store holds after these NDJSON bodies, in order: the latest values per
    ``(src, action)``, as ``stored_edges`` returns them."""
    state: dict[tuple[int, int], tuple[Any, ...]] = {}
    for body in bodies:
        for line in body.splitlines():
            if line.strip():
                e = json.loads(line)
                reward = e.get("reward")
                state[(e["src"], e["action"])] = (
                    e["dst"], float(e["q"]), None if reward is None else float(reward),
                    e.get("visits", 0))
    return sorted((s, a, *v) for (s, a), v in state.items())
