"""Engines and sessions for SQLite and PostgreSQL, and upgrading the schema to head."""

from __future__ import annotations

import fcntl
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Connection, Engine, create_engine, event, make_url, text
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool

MIGRATIONS = Path(__file__).resolve().parents[3] / "migrations"
IMMEDIATE = "qstore_immediate"
"""Execution option: open a SQLite transaction with ``BEGIN IMMEDIATE`` (it will write)."""


def make_engine(
    url: str, pool_size: int = 8, max_overflow: int = 16, pool_timeout: float = 30.0
) -> Engine:
    """An engine with the settings qstore relies on for its database kind."""
    pool = {"pool_size": pool_size, "max_overflow": max_overflow, "pool_timeout": pool_timeout}
    if url.startswith("sqlite"):
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": 60}, **pool,
        )
        _configure_sqlite(engine)
        return engine
    return create_engine(url, pool_pre_ping=True, **pool)


def _configure_sqlite(engine: Engine) -> None:
    # pysqlite's own transaction handling defers BEGIN and cannot do SAVEPOINT or
    # BEGIN IMMEDIATE; SQLAlchemy's documented recipe takes it over.
    @event.listens_for(engine, "connect")
    def _connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=60000")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Any) -> None:
        # A write that starts as a read in WAL mode fails at once with SQLITE_BUSY if another
        # writer committed meanwhile; taking the write lock up front makes it wait instead.
        immediate = conn.get_execution_options().get(IMMEDIATE, False)
        # On the driver's connection: every request begins a transaction, and SQLAlchemy's
        # own execution path costs several times what SQLite takes for a BEGIN.
        conn.connection.driver_connection.execute("BEGIN IMMEDIATE" if immediate else "BEGIN")


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def write_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction takes the write lock first, committed on success."""
    with factory() as session:
        session.connection(execution_options={IMMEDIATE: True})
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


MIGRATION_LOCK = 0x7173746F7265  # "qstore"
"""The PostgreSQL advisory lock key that serializes schema upgrades."""


def upgrade(url: str) -> None:
    """Bring the database at ``url`` to the newest schema.

    Replicas that start at once on a fresh database would each create the tables; the
    second would fail. An upgrade therefore holds a lock for its whole run: a PostgreSQL
    advisory lock, or an exclusive lock on a file beside a SQLite database. The one that
    waited then finds the schema at head and does nothing.
    """
    with _migration_lock(url):
        command.upgrade(alembic_config(url), "head")


@contextmanager
def _migration_lock(url: str) -> Iterator[None]:
    parsed = make_url(url)
    if parsed.get_backend_name() == "postgresql":
        engine = create_engine(parsed, poolclass=NullPool)
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT pg_advisory_lock(:key)"), {"key": MIGRATION_LOCK})
                conn.commit()
                try:
                    yield
                finally:
                    conn.execute(text("SELECT pg_advisory_unlock(:key)"),
                                 {"key": MIGRATION_LOCK})
                    conn.commit()
        finally:
            engine.dispose()
        return
    database = parsed.database if parsed.get_backend_name() == "sqlite" else None
    if not database or database == ":memory:" or database.startswith("file:"):
        yield
        return
    with open(f"{database}.migrate-lock", "a+b") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


IN_CHUNK = 500
"""Values per ``IN (…)`` list: well under every database's limit on bound parameters."""


def placeholder(bind: Session | Connection) -> str:
    """The driver's parameter placeholder, for SQL run on its own cursor: ``?`` or ``%s``."""
    dialect = bind.get_bind().dialect if isinstance(bind, Session) else bind.dialect
    return "?" if dialect.name == "sqlite" else "%s"


@contextmanager
def driver_rows(cursor: Any, sql: str, params: tuple[Any, ...], size: int = 1
                ) -> Iterator[Iterator[list[Any]]]:
    """A query's rows in lists of at most ``size`` on a driver's ``cursor``, which it closes
    after. psycopg streams them (libpq's single-row mode, or chunks of ``size`` rows from
    libpq 17), where a plain execute would hold the whole result in libpq's memory; SQLite's
    cursor steps its statement as rows are fetched anyway."""
    rows: Iterator[Any] | None = None
    pieces: Iterator[list[Any]]
    if hasattr(cursor, "stream"):
        import psycopg

        chunked = size > 1 and psycopg.pq.version() >= 170000
        stream = rows = cursor.stream(sql, params, size=size if chunked else 1)
        pieces = iter(lambda: list(islice(stream, size)), [])
    else:
        cursor.execute(sql, params)
        pieces = iter(lambda: cursor.fetchmany(size), [])
    try:
        yield pieces
    finally:
        close = getattr(rows, "close", None)
        if close is not None:  # a stream left early: psycopg ends the query on the server
            close()
        cursor.close()
