"""An ingest's staging table: SQL of staging a request's rows, checking them, and merging
them into ``edges``.

An ingest request stages its rows in a temporary table of its own connection, then merges
them into ``edges`` in one short write transaction: a slow or stalled upload holds no lock
on the store (a SQLite temp table lives outside the main database file; a PostgreSQL one is
private to its session and takes no lock that another session waits for).

The table outlives a request: it is created once per pooled connection, emptied when a
request opens it and again when the request ends, and recreated if the transaction that
created it was rolled back (PostgreSQL drops it then). On PostgreSQL it is emptied with
TRUNCATE: autovacuum never visits temporary tables, so DELETE would leave every staged row
behind as a dead tuple for the life of the connection. A staged request spans several
transactions on one connection, so a PostgreSQL pooler in front of qstore must pool by
session (PgBouncer's ``pool_mode = session``), not by transaction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection

from app.service.store.db import placeholder
from app.service.store.edges import ON_CONFLICT

_STAGING = "qstore_staging"
_STAGING_COLUMNS = "line, src, action, dst, q, reward, visits"
_VECTOR_COLUMNS = "line, src, action, dst, q, rewards, visits"
"""A vector model's row carries its packed rewards where a scalar one has its reward."""
_STAGING_TYPES = ("int8", "int8", "int8", "int8", "float8", "float8", "int8")
"""PostgreSQL types of the staging columns, for a binary COPY."""
_VECTOR_TYPES = ("int8", "int8", "int8", "int8", "float8", "bytea", "int8")


def _cursor_executemany(conn: Connection, sql: str, rows: Sequence[tuple[Any, ...]]) -> None:
    cursor = conn.connection.cursor()
    try:
        cursor.executemany(sql, rows)
    finally:
        cursor.close()


def _is_psycopg(conn: Connection) -> bool:
    return conn.dialect.name == "postgresql" and conn.dialect.driver == "psycopg"


def open_staging(conn: Connection) -> None:
    """Create (once per connection) and empty this connection's staging table."""
    conn.exec_driver_sql(
        f"CREATE TEMP TABLE IF NOT EXISTS {_STAGING} (line BIGINT NOT NULL, src BIGINT NOT NULL,"
        " action BIGINT NOT NULL, dst BIGINT NOT NULL, q DOUBLE PRECISION,"
        f" reward DOUBLE PRECISION, rewards {_blob(conn)}, visits BIGINT NOT NULL)"
    )
    if conn.dialect.name == "postgresql":
        conn.exec_driver_sql(f"TRUNCATE {_STAGING}")
    else:
        conn.exec_driver_sql(f"DELETE FROM {_STAGING}")


def _blob(conn: Connection) -> str:
    return "BLOB" if conn.dialect.name == "sqlite" else "BYTEA"


def stage_edges(conn: Connection, rows: Sequence[tuple[Any, ...]], vector: bool = False) -> None:
    """Add ``(line, src, action, dst, q, reward, visits)`` rows to the staging table; with
    ``vector``, ``reward`` is a vector model's packed rewards (:mod:`app.service.store.vectors`).

    On PostgreSQL (psycopg 3) the rows go in by one binary ``COPY … FROM STDIN``: several
    times the rows per second of ``executemany``, which costs a round of parameter binding
    per row.
    """
    columns = _VECTOR_COLUMNS if vector else _STAGING_COLUMNS
    if _is_psycopg(conn):
        cursor = conn.connection.cursor()
        try:
            with cursor.copy(
                f"COPY {_STAGING} ({columns}) FROM STDIN (FORMAT BINARY)"
            ) as copy:
                copy.set_types(_VECTOR_TYPES if vector else _STAGING_TYPES)
                write = copy.write_row
                for row in rows:
                    write(row)
        finally:
            cursor.close()
        return
    p = placeholder(conn)
    _cursor_executemany(
        conn, f"INSERT INTO {_STAGING} ({columns}) VALUES ({p}, {p}, {p}, {p}, {p}, {p}, {p})",
        rows,
    )


@dataclass(frozen=True)
class Staged:
    """What the staging table holds: its distinct ``(src, action, dst)`` keys, whether a key
    was staged more than once, and whether an ``(src, action)`` was given two different
    ``dst`` (a contradiction on a deterministic env, two outcomes on a stochastic one)."""

    keys: int
    repeated: bool
    self_contradiction: bool


def staged_summary(conn: Connection) -> Staged:
    """One pass over the staging table (the common case needs no other)."""
    rows, keys, most = conn.exec_driver_sql(
        "SELECT COALESCE(SUM(n), 0), COALESCE(SUM(n_dst), 0), COALESCE(MAX(n_dst), 0)"
        f" FROM (SELECT COUNT(*) AS n, COUNT(DISTINCT dst) AS n_dst FROM {_STAGING}"
        " GROUP BY src, action) AS k"
    ).one()
    return Staged(keys=int(keys), repeated=int(rows) > int(keys),
                  self_contradiction=int(most) > 1)


@dataclass(frozen=True)
class SelfContradiction:
    """Two staged lines give one ``(src, action)`` two ``dst``."""

    line: int
    src: int
    action: int
    dst: int
    earlier_line: int
    earlier_dst: int


@dataclass(frozen=True)
class StoredContradiction:
    """A staged line's ``dst`` differs from the model's stored edge's."""

    line: int
    src: int
    action: int
    dst: int
    stored_dst: int


@dataclass(frozen=True)
class CountDecrease:
    """A staged line's count n(s, a, s') is lower than the model's stored one (counts are
    absolute: a re-upload sends the total)."""

    line: int
    src: int
    action: int
    dst: int
    visits: int
    stored_visits: int


def staged_self_contradiction(conn: Connection) -> SelfContradiction | None:
    """The first staged ``(src, action)`` given two different ``dst`` (at its first
    contradicting line), or ``None``."""
    key = conn.exec_driver_sql(
        f"SELECT src, action FROM {_STAGING} GROUP BY src, action"
        " HAVING MIN(dst) <> MAX(dst) ORDER BY MIN(line) LIMIT 1"
    ).first()
    if key is None:
        return None
    p = placeholder(conn)
    lines = conn.exec_driver_sql(
        f"SELECT line, dst FROM {_STAGING} WHERE src = {p} AND action = {p} ORDER BY line",
        (key[0], key[1]),
    ).all()
    first_line, first_dst = lines[0]
    line, dst = next((ln, d) for ln, d in lines if d != first_dst)
    return SelfContradiction(int(line), int(key[0]), int(key[1]), int(dst), int(first_line),
                             int(first_dst))


def _first_staged_against_stored(conn: Connection, model_id: int, columns: str,
                                 condition: str) -> tuple[int, ...] | None:
    """``(line, src, action, dst, *columns)`` of the first staged line that, joined to the
    model's stored edge ``e`` of its ``(src, action)``, meets ``condition``, or ``None``."""
    p = placeholder(conn)
    row = conn.exec_driver_sql(
        # CROSS JOIN: SQLite then keeps the staged rows outside, each probing the key; its
        # planner would otherwise scan the staging table once per stored edge of the model
        f"SELECT s.line, s.src, s.action, s.dst, {columns} FROM {_STAGING} s CROSS JOIN edges e"
        f" WHERE e.model_id = {p} AND e.src = s.src AND e.action = s.action AND {condition}"
        " ORDER BY s.line LIMIT 1",
        (model_id,),
    ).first()
    return None if row is None else tuple(int(v) for v in row)


def staged_contradiction(conn: Connection, model_id: int) -> StoredContradiction | None:
    """The first staged line whose ``dst`` contradicts the model's stored edge, or
    ``None``."""
    row = _first_staged_against_stored(conn, model_id, "e.dst", "e.dst <> s.dst")
    return None if row is None else StoredContradiction(*row)


def staged_count_decrease(conn: Connection, model_id: int) -> CountDecrease | None:
    """The first staged line whose count is lower than the model's stored edge's, or
    ``None``."""
    row = _first_staged_against_stored(conn, model_id, "s.visits, e.visits",
                                       "e.dst = s.dst AND s.visits < e.visits")
    return None if row is None else CountDecrease(*row)


def merge_staged(conn: Connection, model_id: int, repeated: bool | None = None,
                 stochastic: bool = False) -> int:
    """Upsert the staged rows into the model's edges; of a key ``(src, action, dst)`` staged
    twice the last line wins (values are absolute). Returns how many keys were written.

    What the env's dynamics refuse is not written, so fewer keys written than staged means a
    refusal, which the caller names and rolls back: on a deterministic env a row whose
    ``dst`` contradicts the stored edge of its ``(src, action)`` (:func:`staged_contradiction`
    finds it), on a stochastic env a row that would lower a stored count
    (:func:`staged_count_decrease`). Both are tested by the statement's own probes.
    ``repeated`` is :attr:`Staged.repeated` when the caller knows it already.
    """
    if repeated is None:
        repeated = conn.exec_driver_sql(
            f"SELECT 1 FROM {_STAGING} GROUP BY src, action, dst HAVING COUNT(*) > 1 LIMIT 1"
        ).first() is not None
    result = conn.exec_driver_sql(*merge_statement(conn, model_id, repeated, stochastic))
    return int(result.rowcount)


def merge_statement(conn: Connection, model_id: int, repeated: bool, stochastic: bool
                    ) -> tuple[str, tuple[int, ...]]:
    """The SQL of :func:`merge_staged` and its parameters."""
    p = placeholder(conn)
    last_only = (
        f" AND line IN (SELECT MAX(line) FROM {_STAGING} GROUP BY src, action, dst)"
        if repeated else ""
    )
    # A deterministic env's (src, action) keeps its one stored dst: a probe of the key's
    # prefix per staged row (a scalar subquery, which no planner turns into a join reading all
    # of the model's edges on every merge). A stochastic env's counts only grow.
    params: tuple[int, ...] = (model_id,)
    if stochastic:
        keep, on_conflict = "", ON_CONFLICT + " WHERE excluded.visits >= edges.visits"
    else:
        keep = (f" AND (SELECT e.dst FROM edges e WHERE e.model_id = {p}"
                " AND e.src = s.src AND e.action = s.action AND e.dst <> s.dst LIMIT 1) IS NULL")
        on_conflict = ON_CONFLICT
        params = (model_id, model_id)
    # `WHERE TRUE` keeps SQLite's parser from reading ON CONFLICT as a join constraint. With
    # one row per key (PostgreSQL refuses to update a row twice in one statement; lines are
    # unique, so MAX(line) picks one row of each key), in key order: the index is written in
    # order, and two merges into the same rows can never take their row locks in opposite
    # orders (the caller holds the model's row lock as well).
    sql = ("INSERT INTO edges (model_id, src, action, dst, q, reward, rewards, visits)"
           f" SELECT {p}, s.src, s.action, s.dst, s.q, s.reward, s.rewards, s.visits"
           f" FROM {_STAGING} s WHERE TRUE{last_only}{keep} ORDER BY s.src, s.action, s.dst"
           + on_conflict)
    return sql, params
