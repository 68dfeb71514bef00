"""All of qstore's SQL. Functions take a Session; the caller owns the transaction."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from itertools import chain
from typing import Any

import numpy as np
from sqlalchemy import Connection, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict, NotFound
from app.graph import FloatArray, ModelEdges, TermMeta
from app.store import vectors
from app.store.tables import Edge, Env, Model

EDGE_COLUMNS = ("src", "action", "dst", "q", "reward", "visits")


# -- envs -------------------------------------------------------------------------------------


def create_env(session: Session, **fields: Any) -> Env:
    env = Env(**fields)
    try:
        # A savepoint: a taken name undoes this insert only, not the caller's transaction.
        with session.begin_nested():
            session.add(env)
    except IntegrityError as exc:
        name = fields["name"]
        raise Conflict(f"an env named {name!r} exists already", name=name) from exc
    return env


def get_env(session: Session, name: str) -> Env | None:
    return session.scalars(select(Env).where(Env.name == name)).one_or_none()


def list_envs(session: Session) -> Sequence[Env]:
    return session.scalars(select(Env).order_by(Env.id)).all()


# -- models -----------------------------------------------------------------------------------


def create_model(session: Session, env: Env, **fields: Any) -> Model:
    """A new model of ``fields['task']``, one version past the task's newest.

    Two writers creating a model of the same task at once would both read the same newest
    version: the env's row is locked first (PostgreSQL; a SQLite write transaction holds the
    database's one write lock already), so the second waits and reads the first's version.
    """
    session.execute(select(Env.id).where(Env.id == env.id).with_for_update(key_share=True))
    newest = session.scalar(
        select(func.max(Model.version)).where(Model.env_id == env.id, Model.task == fields["task"])
    )
    model = Model(env_id=env.id, version=(newest or 0) + 1, status="training", revision=0, **fields)
    session.add(model)
    session.flush()
    return model


def get_model(
    session: Session, model_id: int, lock: bool = False
) -> tuple[Model, Env] | None:
    """A model and its env; with ``lock``, the model's row stays locked until the transaction
    ends (``FOR NO KEY UPDATE`` on PostgreSQL, where a seal, an ingest's merge and a revision
    bump of the same model then wait for each other; a SQLite write transaction holds the
    database's write lock already)."""
    stmt = select(Model, Env).join(Env, Model.env_id == Env.id).where(Model.id == model_id)
    if lock:
        stmt = stmt.with_for_update(of=Model.__table__, key_share=True)
    row = session.execute(stmt).one_or_none()
    return None if row is None else (row[0], row[1])


def require_training(session: Session, model_id: int, lock: bool = False) -> tuple[Model, Env]:
    """The model and its env if it takes edges: 404 if there is no such model, 409 if it is
    sealed. The one place this rule is checked (ingest, Q-table upload, their merges)."""
    found = get_model(session, model_id, lock=lock)
    if found is None:
        raise NotFound(f"no model with id {model_id}", model=model_id)
    if found[0].status != "training":
        raise Conflict(f"model {model_id} is sealed ({found[0].status}): it accepts no more "
                       "edges", model=model_id)
    return found


@dataclass(frozen=True)
class ModelRef:
    """What a compose needs of a model, read without the ORM (the compose hot path)."""

    id: int
    env_id: int
    task: str
    status: str
    revision: int
    gamma: float
    algorithm: str
    alpha: float | None
    episodes: int | None
    seed: int | None
    components: tuple[str, ...] | None
    """A vector-reward model's reward names; ``None``: one scalar reward."""

    @classmethod
    def from_row(cls, row: Sequence[Any]) -> ModelRef:
        values = dict(zip(_MODEL_REF_COLUMNS, row, strict=True))
        # a JSON column reaches the driver's cursor as text on SQLite, decoded on PostgreSQL
        names = values["components"]
        if isinstance(names, str):
            names = json.loads(names)
        values["components"] = None if names is None else tuple(names)
        return cls(**values)

    @property
    def meta(self) -> TermMeta:
        return TermMeta(model_id=self.id, task=self.task, algorithm=self.algorithm,
                        gamma=self.gamma, alpha=self.alpha, episodes=self.episodes,
                        seed=self.seed)


_MODEL_REF_COLUMNS = tuple(f.name for f in fields(ModelRef))


def get_model_refs(session: Session, model_ids: Sequence[int]) -> dict[int, ModelRef]:
    """The models' compose-relevant columns, by one query on the driver's cursor: this is on
    every compose, and building the statement through SQLAlchemy costs more than running it."""
    ids = sorted(set(model_ids))
    if not ids:
        return {}
    p = _placeholder(session)
    sql = (f"SELECT {', '.join(_MODEL_REF_COLUMNS)} FROM models"
           f" WHERE id IN ({', '.join([p] * len(ids))})")
    cursor = session.connection().connection.cursor()
    try:
        cursor.execute(sql, ids)
        rows = cursor.fetchall()
    finally:
        cursor.close()
    return {int(r[0]): ModelRef.from_row(r) for r in rows}


def count_edges(session: Session, model_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(Edge.model_id, func.count())
        .where(Edge.model_id.in_(model_ids))
        .group_by(Edge.model_id)
    ).all()
    counts = {int(m): int(n) for m, n in rows}
    return {m: counts.get(m, 0) for m in model_ids}


def bump_revision(session: Session, model_id: int) -> None:
    session.execute(
        update(Model).where(Model.id == model_id).values(revision=Model.revision + 1)
    )


def seal_model(session: Session, model: Model) -> None:
    model.status = "ready"
    model.sealed_at = datetime.now(UTC)
    model.revision = model.revision + 1
    session.flush()


# -- edges ------------------------------------------------------------------------------------


ON_CONFLICT = (
    " ON CONFLICT (model_id, src, action) DO UPDATE"
    " SET q = excluded.q, reward = excluded.reward, rewards = excluded.rewards,"
    " visits = excluded.visits"
    # A stored edge's dst never changes (the MDP is deterministic): a contradicting row
    # becomes a no-op, which the caller sees as a short rowcount.
    " WHERE edges.dst = excluded.dst"
)
"""How a written edge meets a stored one: every write of edges (the staged merge, the row
upsert, the benchmarks' baselines) ends with it."""


def upsert_statement(p: str) -> str:
    """``INSERT … ON CONFLICT`` of rows ``(model_id, src, action, dst, q, reward, visits)``
    with the driver's placeholder ``p`` (``?`` or ``%s``)."""
    return ("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
            f" VALUES ({', '.join([p] * 7)})" + ON_CONFLICT)


def _placeholder(session: Session) -> str:
    return "?" if session.get_bind().dialect.name == "sqlite" else "%s"


def upsert_edges(session: Session, rows: Sequence[tuple[Any, ...]]) -> int:
    """Insert or update edges ``(model_id, src, action, dst, q, reward, visits)``.

    Returns how many rows were written: fewer than given means some row contradicted a
    stored ``dst``. Runs on the driver's cursor: per-row parameter objects would cost more
    than the database's own work.
    """
    if not rows:
        return 0
    cursor = session.connection().connection.cursor()
    try:
        cursor.executemany(upsert_statement(_placeholder(session)), rows)
        return int(cursor.rowcount)
    finally:
        cursor.close()


# -- ingest staging ----------------------------------------------------------------------------
# An ingest request stages its rows in a temporary table of its own connection, then merges
# them into ``edges`` in one short write transaction: a slow or stalled upload holds no lock
# on the store (a SQLite temp table lives outside the main database file; a PostgreSQL one is
# private to its session and takes no lock that another session waits for).
#
# The table outlives a request: it is created once per pooled connection, emptied when a
# request opens it and again when the request ends, and recreated if the transaction that
# created it was rolled back (PostgreSQL drops it then). On PostgreSQL it is emptied with
# TRUNCATE: autovacuum never visits temporary tables, so DELETE would leave every staged row
# behind as a dead tuple for the life of the connection. A staged request spans several
# transactions on one connection, so a PostgreSQL pooler in front of qstore must pool by
# session (PgBouncer's ``pool_mode = session``), not by transaction.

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


def _p(conn: Connection) -> str:
    return "?" if conn.dialect.name == "sqlite" else "%s"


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
    ``vector``, ``reward`` is a vector model's packed rewards (:mod:`app.store.vectors`).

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
    p = _p(conn)
    _cursor_executemany(
        conn, f"INSERT INTO {_STAGING} ({columns}) VALUES ({p}, {p}, {p}, {p}, {p}, {p}, {p})",
        rows,
    )


@dataclass(frozen=True)
class Staged:
    """What the staging table holds: its distinct ``(src, action)`` keys, whether a key was
    staged more than once, and whether a key was given two different ``dst``."""

    keys: int
    repeated: bool
    self_contradiction: bool


def staged_summary(conn: Connection) -> Staged:
    """One pass over the staging table (the common case needs no other)."""
    row = conn.exec_driver_sql(
        "SELECT COUNT(*), COALESCE(MAX(n), 0), COALESCE(SUM(CASE WHEN lo <> hi THEN 1 END), 0)"
        f" FROM (SELECT COUNT(*) AS n, MIN(dst) AS lo, MAX(dst) AS hi FROM {_STAGING}"
        " GROUP BY src, action) AS k"
    ).one()
    return Staged(keys=int(row[0]), repeated=int(row[1]) > 1, self_contradiction=int(row[2]) > 0)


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


def staged_self_contradiction(conn: Connection) -> SelfContradiction | None:
    """The first staged ``(src, action)`` given two different ``dst`` (at its first
    contradicting line), or ``None``."""
    key = conn.exec_driver_sql(
        f"SELECT src, action FROM {_STAGING} GROUP BY src, action"
        " HAVING MIN(dst) <> MAX(dst) ORDER BY MIN(line) LIMIT 1"
    ).first()
    if key is None:
        return None
    p = _p(conn)
    lines = conn.exec_driver_sql(
        f"SELECT line, dst FROM {_STAGING} WHERE src = {p} AND action = {p} ORDER BY line",
        (key[0], key[1]),
    ).all()
    first_line, first_dst = lines[0]
    line, dst = next((ln, d) for ln, d in lines if d != first_dst)
    return SelfContradiction(int(line), int(key[0]), int(key[1]), int(dst), int(first_line),
                             int(first_dst))


def staged_contradiction(conn: Connection, model_id: int) -> StoredContradiction | None:
    """The first staged line whose ``dst`` contradicts the model's stored edge, or
    ``None``."""
    p = _p(conn)
    row = conn.exec_driver_sql(
        f"SELECT s.line, s.src, s.action, s.dst, e.dst FROM {_STAGING} s"
        f" JOIN edges e ON e.model_id = {p} AND e.src = s.src AND e.action = s.action"
        " WHERE e.dst <> s.dst ORDER BY s.line LIMIT 1",
        (model_id,),
    ).first()
    return None if row is None else StoredContradiction(*(int(v) for v in row))


def merge_staged(conn: Connection, model_id: int, repeated: bool | None = None) -> int:
    """Upsert the staged rows into the model's edges; of a key staged twice the last line
    wins (values are absolute). Returns how many keys were written.

    A staged row whose ``dst`` contradicts the stored edge is not written (the conflict
    arbiter's own probe finds it, at no extra cost), so fewer keys written than staged
    means a contradiction: the caller finds it with :func:`staged_contradiction` and rolls
    back. ``repeated`` is :attr:`Staged.repeated` when the caller knows it already.
    """
    p = _p(conn)
    if repeated is None:
        repeated = conn.exec_driver_sql(
            f"SELECT 1 FROM {_STAGING} GROUP BY src, action HAVING COUNT(*) > 1 LIMIT 1"
        ).first() is not None
    last_only = (
        f" AND line IN (SELECT MAX(line) FROM {_STAGING} GROUP BY src, action)"
        if repeated else ""
    )
    # `WHERE TRUE` keeps SQLite's parser from reading ON CONFLICT as a join constraint. With
    # one row per key (PostgreSQL refuses to update a row twice in one statement; lines are
    # unique, so MAX(line) picks one row of each key), in key order: the index is written in
    # order, and two merges into the same rows can never take their row locks in opposite
    # orders (the caller holds the model's row lock as well).
    result = conn.exec_driver_sql(
        "INSERT INTO edges (model_id, src, action, dst, q, reward, rewards, visits)"
        f" SELECT {p}, src, action, dst, q, reward, rewards, visits FROM {_STAGING}"
        f" WHERE TRUE{last_only} ORDER BY src, action" + ON_CONFLICT,
        (model_id,),
    )
    return int(result.rowcount)


_EDGE_SELECT = "SELECT e.src, e.action, e.dst, {q}, e.visits, {reward} FROM edges e"
_NULL_AS_INF = {"sqlite": "IFNULL({}, 1e999)", "postgresql": "COALESCE({}, 'Infinity')"}
"""A NULL q or reward comes back as +inf (a stored one is always finite) so that rows stay
numeric and convert to numpy without a Python loop; it becomes NaN on arrival."""

_WHOLE_MODEL = _EDGE_SELECT + " WHERE e.model_id = {p} ORDER BY e.src, e.action"
_REACHABLE = (
    "WITH RECURSIVE reach(state) AS ("
    " SELECT CAST({p} AS BIGINT)"
    " UNION"
    " SELECT e.dst FROM edges e JOIN reach r ON e.src = r.state WHERE e.model_id = {p}"
    ") " + _EDGE_SELECT + " JOIN reach r ON e.src = r.state"
    " WHERE e.model_id = {p} ORDER BY e.src, e.action"
)
_FETCH_ROWS = 65_536
_INT_COLUMNS = [0, 1, 2, 4]
"""src, action, dst, visits of an edge row; q and reward are :data:`_REAL_COLUMNS`."""
_REAL_COLUMNS = [3, 5]
_EXACT_FLOAT = 2.0**53
"""Integers below it convert through a float64 exactly (one C-level pass for the rows)."""


def _nan_where_inf(values: np.ndarray[Any, np.dtype[np.float64]]) -> FloatArray:
    out = np.ascontiguousarray(values)
    out[np.isposinf(out)] = np.nan
    return out


def load_edges(
    session: Session, model_id: int, gamma: float, start: int | None = None,
    meta: TermMeta | None = None, components: Sequence[str] = (),
) -> ModelEdges:
    """One model's edges; with ``start``, only those it reaches, by one recursive query.
    ``components``: a vector-reward model's reward names (its rewards load as ``[k, E]``).

    Rows are read through the driver's own cursor into numpy a chunk at a time: building a
    Row object per edge would cost more than the database's own work. A vector model's
    packed rewards are joined per chunk and decoded by one ``frombuffer``.
    """
    dialect = session.get_bind().dialect.name
    p = _placeholder(session)
    null = _NULL_AS_INF.get(dialect, _NULL_AS_INF["postgresql"])
    k = len(components)
    columns = {"q": null.format("e.q"),
               "reward": "e.rewards" if k else null.format("e.reward")}
    params: tuple[int, ...]
    if start is None:
        sql, params = _WHOLE_MODEL.format(p=p, **columns), (model_id,)
    else:
        sql, params = _REACHABLE.format(p=p, **columns), (start, model_id, model_id)
    cursor = session.connection().connection.cursor()
    ints, reals = [], []
    blobs: list[bytes] = []
    try:
        cursor.execute(sql, params)
        while rows := cursor.fetchmany(_FETCH_ROWS):
            if k:
                cols = list(zip(*rows, strict=True))
                ints.append(np.array((*cols[:3], cols[4]), dtype=np.int64))
                reals.append(np.array(cols[3:4], dtype=np.float64))
                blobs.extend(cols[5])
                continue
            flat = np.fromiter(chain.from_iterable(rows), dtype=np.float64, count=6 * len(rows))
            chunk = flat.reshape(-1, 6).T
            if np.abs(chunk[_INT_COLUMNS]).max() < _EXACT_FLOAT:
                ints.append(chunk[_INT_COLUMNS].astype(np.int64))
            else:  # ids past 2⁵³ (they go up to 2⁶³−1): exact, from the driver's own ints
                src, action, dst, _, visits, _ = zip(*rows, strict=True)
                ints.append(np.array((src, action, dst, visits), dtype=np.int64))
            reals.append(chunk[_REAL_COLUMNS])
    finally:
        cursor.close()
    as_int = np.concatenate(ints, axis=1) if ints else np.empty((4, 0), dtype=np.int64)
    table = np.concatenate(reals, axis=1) if reals else np.empty((1 if k else 2, 0))
    reward = vectors.unpack(blobs, k).T.copy() if k else _nan_where_inf(table[1])
    return ModelEdges(
        src=as_int[0], action=as_int[1], dst=as_int[2],
        q=_nan_where_inf(table[0]), reward=reward, visits=as_int[3], gamma=gamma,
        meta=meta or TermMeta(model_id=model_id, gamma=gamma), components=tuple(components),
    )
