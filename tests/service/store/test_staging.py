"""The ingest staging table and the merge, on both databases: de-duplication, contradictions,
and the temporary table's lifetime on pooled connections (PostgreSQL drops a temporary table
whose creating transaction rolled back; autovacuum never visits one)."""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator

import pytest
from sqlalchemy import Connection, Engine, text
from sqlalchemy.orm import Session

from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import staging
from app.service.store.db import make_engine, session_factory, upgrade, write_session
from app.service.store.tables import Env, Model


@pytest.fixture(scope="module")
def url(databases) -> str:
    url = databases.new("staging")
    upgrade(url)
    return url


@pytest.fixture(scope="module")
def engine(url) -> Iterator[Engine]:
    engine = make_engine(url)
    yield engine
    engine.dispose()


@pytest.fixture
def model_id(engine, request) -> int:
    sessions = session_factory(engine)
    with write_session(sessions) as session:
        env = env_repo.create_env(session, name=f"staging-{request.node.name}-{random.random()}",
                                  n_states=1000, n_actions=4, start=0, goals=[999], horizon=50)
        return model_repo.create_model(session, env, task="t", algorithm="external", gamma=0.9).id


def stored(conn: Connection, model_id: int) -> list[tuple]:
    return [tuple(r) for r in conn.execute(
        text("SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = :m"
             " ORDER BY src, action, dst"), {"m": model_id})]


def staged_count(conn: Connection) -> int:
    n = int(conn.exec_driver_sql("SELECT count(*) FROM qstore_staging").scalar_one())
    conn.rollback()
    return n


def relation_size(conn: Connection) -> int:
    n = int(conn.exec_driver_sql("SELECT pg_relation_size('qstore_staging')").scalar_one())
    conn.rollback()
    return n


def stage(conn: Connection, rows: list[tuple]) -> None:
    with conn.begin():
        staging.open_staging(conn)
        staging.stage_edges(conn, rows)


def test_merge_of_many_repeated_keys_keeps_each_key_s_last_line(engine, model_id):
    """ON CONFLICT DO UPDATE may not touch a row twice in one statement (PostgreSQL refuses):
    of every key staged several times exactly one row, its last line's, is merged."""
    rng = random.Random(5)
    rows = []
    for line in range(1, 3001):
        src, action = rng.randrange(200), rng.randrange(4)
        rows.append((line, src, action, (src * 7 + action) % 1000, float(line),
                     rng.choice([None, float(-line)]), line))
    expected = {}
    for row in rows:  # lines in order: the last one of a key wins
        expected[(row[1], row[2])] = row[1:]
    with engine.connect() as conn:
        # some keys are stored already, with the same dst: they are updated
        with conn.begin():
            edge_repo.upsert_edges(Session(bind=conn), [
                (model_id, s, a, (s * 7 + a) % 1000, -1.0, None, 0) for s in range(0, 200, 3)
                for a in range(4)])
        stage(conn, rows)
        with conn.begin():
            staged = staging.staged_summary(conn)
            assert staged == staging.Staged(keys=len(expected), repeated=True,
                                            self_contradiction=False)
            assert staging.merge_staged(conn, model_id, staged.repeated) == len(expected)
        got = {(r[0], r[1]): r for r in stored(conn, model_id) if r[3] != -1.0}
        assert got == expected


def test_merge_counts_a_contradiction_with_a_stored_edge_as_not_written(engine, model_id):
    with engine.connect() as conn:
        with conn.begin():
            edge_repo.upsert_edges(Session(bind=conn), [(model_id, 1, 0, 2, 1.0, 1.0, 1)])
        stage(conn, [(1, 0, 0, 1, 1.0, None, 1), (2, 1, 0, 3, 9.0, 9.0, 9),
                     (3, 2, 0, 3, 1.0, None, 1)])
        with conn.begin():
            staged = staging.staged_summary(conn)
            assert (staged.keys, staged.repeated) == (3, False)
            assert staging.merge_staged(conn, model_id) == 2  # short by the contradicting line
            assert staging.staged_contradiction(conn, model_id) == staging.StoredContradiction(
                2, 1, 0, 3, 2)
            conn.rollback()
        assert stored(conn, model_id) == [(1, 0, 2, 1.0, 1.0, 1)]


def partition_of(conn: Connection, model_id: int) -> str | None:
    """The partition of ``edges`` that holds a model's rows (``None``: not partitioned)."""
    if conn.dialect.name != "postgresql":
        return None
    bound = "pg_get_expr(c.relpartbound, c.oid)"
    return conn.execute(text(
        "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid"
        " WHERE i.inhparent = 'edges'::regclass AND satisfies_hash_partition('edges'::regclass,"
        f" (regexp_match({bound}, 'modulus (\\d+)'))[1]::int,"
        f" (regexp_match({bound}, 'remainder (\\d+)'))[1]::int, CAST(:m AS integer))"),
        {"m": model_id}).scalar_one_or_none()


def _rows_removed_on_edges(plan: dict) -> int:
    """Rows that a PostgreSQL plan's nodes on ``edges`` (or its partitions) read and threw
    away, over the whole run of an ``EXPLAIN ANALYZE``."""
    here = plan.get("Rows Removed by Filter", 0) if str(
        plan.get("Relation Name", "")).startswith("edges") else 0
    return here * plan.get("Actual Loops", 1) + sum(
        _rows_removed_on_edges(child) for child in plan.get("Plans", []))


def test_the_merge_probes_the_key_when_the_statistics_predate_the_model(engine, databases):
    """A new model's merge probes each staged row's ``(model, src, action)`` by the primary
    key even when the table's statistics, gathered while it held only other models' rows,
    know nothing of this model. (With an index on ``(model_id, dst)`` PostgreSQL planned the
    probe on that one, estimating the new model at one row, and read all of the model's
    stored rows per staged row: a quadratic ingest.)"""
    with engine.connect() as conn:
        sessions = session_factory(engine)
        with write_session(sessions) as session:
            env = env_repo.create_env(session, name=f"stats-{random.random()}", n_states=10**6,
                                      n_actions=4, start=0, goals=[10**6 - 1], horizon=50)
            new = model_repo.create_model(session, env, task="new", algorithm="external",
                                          gamma=0.9).id
            # the old rows in the new model's partition, whose statistics the planner reads
            while True:
                old = model_repo.create_model(session, env, task="old", algorithm="external",
                                              gamma=0.9).id
                if partition_of(conn, old) == partition_of(conn, new):
                    break
        conn.rollback()
        n = 3000
        with conn.begin():
            edge_repo.upsert_edges(Session(bind=conn), [(old, s, a, s + 1, 1.0, 1.0, 1)
                                                        for s in range(5 * n) for a in range(2)])
        conn.exec_driver_sql("ANALYZE" if databases.kind == "sqlite" else "ANALYZE edges")
        conn.commit()
        with conn.begin():  # the new model's first request, after the statistics
            edge_repo.upsert_edges(Session(bind=conn), [(new, s, 0, s + 1, 1.0, 1.0, 1)
                                                        for s in range(n)])
        stage(conn, [(i + 1, s, 0, s + 1, 2.0, 1.0, 2) for i, s in enumerate(range(n))])
        sql, params = staging.merge_statement(conn, new, repeated=False, stochastic=False)
        with conn.begin():
            if databases.kind == "postgresql":
                plan = conn.exec_driver_sql("EXPLAIN (ANALYZE, FORMAT JSON) " + sql,
                                            params).scalar_one()[0]["Plan"]
                # each probe may read the staged key's own row (same dst) and nothing else
                assert _rows_removed_on_edges(plan) <= n
            else:
                details = [r[-1] for r in conn.exec_driver_sql("EXPLAIN QUERY PLAN " + sql,
                                                               params)]
                assert any("PRIMARY KEY (model_id=? AND src=? AND action=?)" in d
                           for d in details), details
            conn.rollback()


def test_summary_sees_a_self_contradiction(engine):
    with engine.connect() as conn:
        stage(conn, [(1, 0, 0, 1, 1.0, None, 1), (2, 0, 0, 2, 1.0, None, 1)])
        with conn.begin():
            # two keys (src, action, dst), none repeated, one (src, action) given two dst
            assert staging.staged_summary(conn) == staging.Staged(2, False, True)
            found = staging.staged_self_contradiction(conn)
            assert found == staging.SelfContradiction(2, 0, 0, 2, 1, 1)
        stage(conn, [])
        with conn.begin():
            assert staging.staged_summary(conn) == staging.Staged(0, False, False)


def test_a_stochastic_merge_keeps_every_successor_and_refuses_a_lower_count(engine, model_id):
    """On a stochastic env two dst of one (src, action) are two outcomes, each updated by its
    own key; a count lower than the stored one is not written, and is named."""
    with engine.connect() as conn:
        with conn.begin():
            edge_repo.upsert_edges(Session(bind=conn), [(model_id, 1, 0, 2, 1.0, 1.0, 4)])
        stage(conn, [(1, 1, 0, 3, 1.0, None, 1), (2, 1, 0, 2, 2.0, 2.0, 5),
                     (3, 1, 0, 3, 1.5, 0.5, 2)])
        with conn.begin():
            staged = staging.staged_summary(conn)
            assert staged == staging.Staged(2, True, True)
            assert staging.merge_staged(conn, model_id, staged.repeated, stochastic=True) == 2
        assert stored(conn, model_id) == [(1, 0, 2, 2.0, 2.0, 5), (1, 0, 3, 1.5, 0.5, 2)]
        conn.rollback()
        stage(conn, [(1, 1, 0, 2, 2.0, 2.0, 6), (2, 1, 0, 3, 1.5, 0.5, 1)])
        with conn.begin():
            assert staging.merge_staged(conn, model_id, stochastic=True) == 1  # short by one
            assert staging.staged_count_decrease(conn, model_id) == staging.CountDecrease(
                2, 1, 0, 3, 1, 2)
            conn.rollback()
        assert stored(conn, model_id) == [(1, 0, 2, 2.0, 2.0, 5), (1, 0, 3, 1.5, 0.5, 2)]


def test_staging_is_private_to_its_connection(engine):
    with engine.connect() as one, engine.connect() as two:
        stage(one, [(1, 0, 0, 1, 1.0, None, 1)])
        stage(two, [(1, 5, 0, 6, 1.0, None, 1), (2, 6, 0, 7, 1.0, None, 1)])
        assert (staged_count(one), staged_count(two)) == (1, 2)


def test_table_of_a_rolled_back_transaction_is_made_again(url, model_id):
    """PostgreSQL drops a temporary table whose creating transaction rolls back; the next
    request on the same pooled connection creates it again."""
    pool = make_engine(url, pool_size=1, max_overflow=0)
    try:
        with pool.connect() as conn:
            conn.exec_driver_sql("DROP TABLE IF EXISTS qstore_staging")
            conn.commit()
            with conn.begin():
                staging.open_staging(conn)
                staging.stage_edges(conn, [(1, 0, 0, 1, 1.0, None, 1)])
                conn.rollback()
            stage(conn, [(1, 3, 0, 4, 2.0, 1.0, 2)])
            with conn.begin():
                assert staging.merge_staged(conn, model_id) == 1
            assert stored(conn, model_id) == [(3, 0, 4, 2.0, 1.0, 2)]
    finally:
        pool.dispose()


def test_a_pooled_connection_carries_no_staged_rows_to_its_next_request(url):
    """A request that ended without emptying the table (its process was interrupted
    between statements) leaves rows on the connection; the next one to open it sees none."""
    pool = make_engine(url, pool_size=1, max_overflow=0)
    try:
        with pool.connect() as first:
            stage(first, [(1, 0, 0, 1, 1.0, None, 1), (2, 1, 0, 2, 1.0, None, 1)])
            raw = first.connection.dbapi_connection
        with pool.connect() as second:
            assert second.connection.dbapi_connection is raw  # the same pooled connection
            assert staged_count(second) == 2
            with second.begin():
                staging.open_staging(second)
            assert staged_count(second) == 0
    finally:
        pool.dispose()


def test_emptying_does_not_grow_the_table(engine, databases):
    """PostgreSQL: staged rows are truncated, not deleted. Autovacuum never visits a temporary
    table, so deleted rows would stay behind as dead tuples for the connection's life."""
    if databases.kind != "postgresql":
        pytest.skip("SQLite reuses the pages of deleted rows")
    rows = [(i, i, 0, i + 1, 1.0, None, 1) for i in range(5000)]
    with engine.connect() as conn:
        stage(conn, rows)
        one = relation_size(conn)
        for _ in range(10):
            stage(conn, rows)
        after = relation_size(conn)
    assert after <= one


def test_the_psycopg_path_stages_by_copy(engine, databases):
    """On PostgreSQL the rows arrive by COPY (a ``COPY`` shows in the server's statistics)."""
    if databases.kind != "postgresql":
        pytest.skip("PostgreSQL only")
    rows = [(i + 1, i, 1, i + 1, 0.5 * i, None if i % 2 else float(i), 2**40 + i)
            for i in range(1000)]
    with engine.connect() as conn:
        stage(conn, rows)
        back = conn.exec_driver_sql(
            "SELECT line, src, action, dst, q, reward, visits FROM qstore_staging ORDER BY line"
        ).all()
    assert [tuple(r) for r in back] == rows


# -- locks: writers of the same env or model wait for each other -----------------------------


def _in_thread(fn) -> tuple[threading.Thread, list]:
    out: list = []

    def run() -> None:
        try:
            out.append(fn())
        except BaseException as exc:  # reported by the test
            out.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def test_concurrent_new_versions_of_a_task_wait_for_each_other(engine, url):
    """Two writers creating a model of the same task: the second reads the first's version
    (no duplicate version, no integrity error)."""
    sessions = session_factory(engine)
    with write_session(sessions) as session:
        env = env_repo.create_env(session, name=f"versions-{random.random()}", n_states=3,
                                  n_actions=1, start=0, goals=[2], horizon=5)
    env_id = env.id

    def second() -> int:
        with write_session(sessions) as session:
            return model_repo.create_model(session, session.get_one(Env, env_id), task="a",
                                           algorithm="external", gamma=0.5).version

    with write_session(sessions) as session:
        first = model_repo.create_model(session, session.get_one(Env, env_id), task="a",
                                        algorithm="external", gamma=0.5)
        thread, out = _in_thread(second)
        time.sleep(0.5)
        assert out == []  # waiting for the first writer's transaction
    thread.join(30)
    assert (first.version, out) == (1, [2])


def test_a_locked_model_holds_up_its_seal(engine):
    """An ingest's merge holds the model's row: a seal of it waits until the merge commits."""
    sessions = session_factory(engine)
    with write_session(sessions) as session:
        env = env_repo.create_env(session, name=f"lock-{random.random()}", n_states=3, n_actions=1,
                                  start=0, goals=[2], horizon=5)
        model_id = model_repo.create_model(session, env, task="a", algorithm="external",
                                           gamma=0.5).id

    def seal() -> str:
        with write_session(sessions) as session:
            model = session.get_one(Model, model_id)
            model_repo.seal_model(session, model)
            return model.status

    with write_session(sessions) as session:
        found = model_repo.get_model(session, model_id, lock=True)
        assert found is not None and found[0].status == "training"
        thread, out = _in_thread(seal)
        time.sleep(0.5)
        assert out == []
    thread.join(30)
    assert out == ["ready"]
