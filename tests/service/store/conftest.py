"""The store's tests run on a schema built by the real Alembic migrations: one database a test
module, and a session per test inside a transaction that is rolled back."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from app.service.store.db import make_engine, upgrade


@pytest.fixture(scope="module")
def engine(databases, request) -> Iterator[Engine]:
    url = databases.new(request.module.__name__.rsplit(".", 1)[-1])
    upgrade(url)
    engine = make_engine(url)
    yield engine
    engine.dispose()


@pytest.fixture
def session(engine) -> Iterator[Session]:
    """Joins its connection's outer transaction through SAVEPOINTs, so a function under test
    that rolls back (``create_env`` on a taken name) undoes only its own part."""
    with engine.connect() as connection:
        outer = connection.begin()
        session = Session(bind=connection, join_transaction_mode="create_savepoint")
        try:
            yield session
        finally:
            session.close()
            outer.rollback()
