"""Nothing waits behind the database: with every pooled connection taken, ``/health`` and
``/ready`` still answer at once (``/ready`` on a connection of its own), on both databases;
PostgreSQL out of connection slots is a 503 with ``Retry-After``, never a 500."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from fastapi.testclient import TestClient

from app.service.config import Settings
from app.service.main import create_app
from app.service.store.db import upgrade
from tests.helpers import libpq_url
from tests.service.api.store_helpers import server_with


def test_health_and_ready_answer_with_the_pool_taken(databases):
    url = databases.new("probe")
    upgrade(url)
    app = create_app(Settings(database_url=url, db_pool_size=1, db_max_overflow=0,
                              db_pool_timeout=5))
    web = TestClient(app)
    held = app.state.engine.connect()  # the pool's one connection
    try:
        t0 = time.monotonic()
        assert web.get("/health").status_code == 200
        assert web.get("/ready").status_code == 200
        assert time.monotonic() - t0 < 2.0  # not the 5 s a pooled read would wait
    finally:
        held.close()
        app.state.probe.close()
        app.state.engine.dispose()


def test_no_connection_slot_on_postgresql_is_a_503_with_retry_after(databases):
    if databases.kind != "postgresql":
        pytest.skip("PostgreSQL's connection slots")
    import psycopg
    from sqlalchemy.engine import make_url

    with server_with(databases, db_pool_size=16, db_max_overflow=0) as server:
        name = make_url(server.database_url).database
        admin = make_url(server.database_url).set(database="postgres")
        with psycopg.connect(libpq_url(admin.render_as_string(hide_password=False)),
                             autocommit=True) as pg:
            pg.execute(f'ALTER DATABASE "{name}" CONNECTION LIMIT 1')
            try:
                with httpx.Client(base_url=server.base_url, timeout=60) as http, \
                        ThreadPoolExecutor(16) as pool:
                    responses = list(pool.map(lambda _: http.get("/envs"), range(48)))
            finally:
                pg.execute(f'ALTER DATABASE "{name}" CONNECTION LIMIT -1')
    statuses = [r.status_code for r in responses]
    assert set(statuses) <= {200, 503}, statuses
    refused = [r for r in responses if r.status_code == 503]
    assert refused, statuses
    assert all(r.headers["Retry-After"] == "1" for r in refused)
    assert all(r.headers["content-type"] == "application/problem+json" for r in refused)
