"""Helpers for tests that talk to a live server: unique names, NDJSON bodies, stored counts."""

from __future__ import annotations

import json
import sqlite3
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import httpx
from sqlalchemy import create_engine, text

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


def stored_counts(database_url: str) -> dict[str, int]:
    """Rows in envs, models and edges, read from the database itself (not via the API)."""
    if database_url.startswith("sqlite"):
        con = sqlite3.connect(sqlite_path(database_url), timeout=30)
        try:
            return {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in TABLES}
        finally:
            con.close()
    engine = create_engine(database_url)
    try:
        with engine.connect() as con:
            return {t: con.execute(text(f"SELECT count(*) FROM {t}")).scalar_one() for t in TABLES}
    finally:
        engine.dispose()


def stored_edges(database_url: str, model_id: int) -> list[tuple[Any, ...]]:
    """``(src, action, dst, q, reward, visits)`` of a model, ordered, straight from SQLite."""
    con = sqlite3.connect(sqlite_path(database_url), timeout=30)
    try:
        return con.execute(
            "SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = ?"
            " ORDER BY src, action", (model_id,),
        ).fetchall()
    finally:
        con.close()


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
