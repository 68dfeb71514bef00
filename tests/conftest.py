"""Fixtures for the API, worker and store tests.

``server`` is one real uvicorn process on loopback for the whole session, on a fresh database
that ``database_url`` names. ``database_url`` is the one place that picks the store: add a
PostgreSQL param there (skipping when none is reachable) and every API test runs on both.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from app.client import Client
from app.server_process import running_server
from tests.helpers import Server, unique_name


def _sqlite_url(directory: Path) -> str:
    return f"sqlite:///{directory / 'qstore.db'}"


@pytest.fixture(scope="session", params=["sqlite"])
def database_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    """A fresh, empty database for the session's server."""
    if request.param == "sqlite":
        return _sqlite_url(tmp_path_factory.mktemp("db"))
    raise NotImplementedError(request.param)  # pragma: no cover


@pytest.fixture(scope="session")
def server(database_url: str) -> Iterator[Server]:
    """``qstore serve`` on a free loopback port (it upgrades the schema to head on start)."""
    with running_server(database_url) as base_url:
        yield Server(base_url=base_url, database_url=database_url)


@pytest.fixture
def client(server: Server) -> Iterator[Client]:
    with Client(server.base_url, retries=0) as c:
        yield c


@pytest.fixture
def new_name() -> Callable[[str], str]:
    """``new_name("dag")`` → a unique env name: tests share the session's server."""
    return unique_name
