"""Fixtures for the API, worker and store tests.

``server`` is one real uvicorn process on loopback for the whole session, on a fresh database
that ``database_url`` names. ``databases`` is the one place that picks the store: it is
parametrized with SQLite and PostgreSQL, so every test that uses a database (through
``database_url``, ``server`` or ``databases`` itself) runs on both.

PostgreSQL is the server ``QSTORE_TEST_POSTGRES_URL`` names (see ``tests/databases.py``);
each session makes fresh ``qstore_test_<random>`` databases there and drops them at the end.
When it is not reachable, a local run skips the postgresql half and says so in its summary;
under CI (``CI=true``) the run fails at once instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import pytest

from app.sdk.client import Client
from app.sdk.server_process import running_server
from tests.databases import (
    KINDS,
    Databases,
    drop_stale_postgres_databases,
    in_ci,
    postgres_problem,
    skip_reason,
)
from tests.helpers import Server, unique_name


def pytest_sessionstart(session: pytest.Session) -> None:
    if in_ci() and postgres_problem() is not None:
        pytest.exit(f"CI needs PostgreSQL for the postgresql half of the suite: "
                    f"{postgres_problem()}", returncode=3)
    # Compiled once here into numba's file cache, which every server of the session then
    # loads: in a fresh clone each server would otherwise compile them itself on start, and
    # the first one, on a busy machine, take longer than a server is given to come up.
    from app.solvers import warm_up

    warm_up()


SLOW_ENV = "QSTORE_TEST_SLOW"
SLOW_REASON = (f"slow: the reliability suite (kill -9, workers, scale-out, Schemathesis) runs "
               f"with {SLOW_ENV}=1 (`make test-all`; CI always does)")


def slow_enabled() -> bool:
    return os.environ.get(SLOW_ENV, "").lower() in ("1", "true", "yes")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if slow_enabled():
        return
    skip = pytest.mark.skip(reason=SLOW_REASON)
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    slow = [r for r in terminalreporter.stats.get("skipped", []) if SLOW_REASON in str(r.longrepr)]
    if slow:
        terminalreporter.write_line(
            f"NOTE: {len(slow)} slow tests skipped; {SLOW_REASON}.", yellow=True, bold=True)
    skipped = [r for r in terminalreporter.stats.get("skipped", [])
               if "skipped the postgresql half" in str(r.longrepr)]
    if skipped:
        terminalreporter.write_line(
            f"NOTE: {skip_reason()} ({len(skipped)} tests); set QSTORE_TEST_POSTGRES_URL or "
            "start PostgreSQL to run them.", yellow=True, bold=True)


@pytest.fixture(scope="session", params=KINDS)
def databases(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Databases]:
    """Fresh, empty databases of one kind (SQLite files, or PostgreSQL databases)."""
    kind: str = request.param
    if kind == "postgresql":
        if postgres_problem() is not None:
            pytest.skip(skip_reason())
        drop_stale_postgres_databases()
    factory = Databases(kind, tmp_path_factory.mktemp(f"db-{kind}"))
    yield factory
    factory.close()


@pytest.fixture(scope="session")
def database_url(databases: Databases) -> str:
    """A fresh, empty database for the session's server."""
    return databases.new("session")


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
