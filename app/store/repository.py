"""All of qstore's SQL. Functions take a Session; the caller owns the transaction."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from itertools import chain
from typing import Any

import numpy as np
from sqlalchemy import Connection, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict
from app.graph import ModelEdges, TermMeta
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
    """A new model of ``fields['task']``, one version past the task's newest."""
    newest = session.scalar(
        select(func.max(Model.version)).where(Model.env_id == env.id, Model.task == fields["task"])
    )
    model = Model(env_id=env.id, version=(newest or 0) + 1, status="training", revision=0, **fields)
    session.add(model)
    session.flush()
    return model


def get_model(session: Session, model_id: int) -> tuple[Model, Env] | None:
    row = session.execute(
        select(Model, Env).join(Env, Model.env_id == Env.id).where(Model.id == model_id)
    ).one_or_none()
    return None if row is None else (row[0], row[1])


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

    @property
    def meta(self) -> TermMeta:
        return TermMeta(model_id=self.id, task=self.task, algorithm=self.algorithm,
                        gamma=self.gamma, alpha=self.alpha, episodes=self.episodes,
                        seed=self.seed)


def get_model_refs(session: Session, model_ids: Sequence[int]) -> dict[int, ModelRef]:
    t = Model.__table__
    rows = session.execute(
        select(t.c.id, t.c.env_id, t.c.task, t.c.status, t.c.revision, t.c.gamma,
               t.c.algorithm, t.c.alpha, t.c.episodes, t.c.seed).where(
            t.c.id.in_(sorted(set(model_ids)))
        )
    ).all()
    return {int(r.id): ModelRef(**r._asdict()) for r in rows}


def list_models(
    session: Session, env: str | None = None, task: str | None = None, status: str | None = None
) -> Sequence[tuple[Model, Env]]:
    stmt = select(Model, Env).join(Env, Model.env_id == Env.id).order_by(Model.id)
    if env is not None:
        stmt = stmt.where(Env.name == env)
    if task is not None:
        stmt = stmt.where(Model.task == task)
    if status is not None:
        stmt = stmt.where(Model.status == status)
    return [(m, e) for m, e in session.execute(stmt).all()]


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


_UPSERT = (
    "INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
    " VALUES ({p}, {p}, {p}, {p}, {p}, {p}, {p})"
    " ON CONFLICT (model_id, src, action) DO UPDATE"
    " SET q = excluded.q, reward = excluded.reward, visits = excluded.visits"
    # A stored edge's dst never changes (the MDP is deterministic): a contradicting row
    # becomes a no-op, which the caller sees as a short rowcount.
    " WHERE edges.dst = excluded.dst"
)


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
        cursor.executemany(_UPSERT.format(p=_placeholder(session)), rows)
        return int(cursor.rowcount)
    finally:
        cursor.close()


# -- ingest staging ----------------------------------------------------------------------------
# An ingest request stages its rows in a temporary table of its own connection, then merges
# them into ``edges`` in one short write transaction: a slow or stalled upload holds no lock
# on the store (a SQLite temp table lives outside the main database file).

_STAGING = "qstore_staging"


def _cursor_executemany(conn: Connection, sql: str, rows: Sequence[tuple[Any, ...]]) -> None:
    cursor = conn.connection.cursor()
    try:
        cursor.executemany(sql, rows)
    finally:
        cursor.close()


def _p(conn: Connection) -> str:
    return "?" if conn.dialect.name == "sqlite" else "%s"


def open_staging(conn: Connection) -> None:
    """Create (once per connection) and empty this connection's staging table."""
    conn.exec_driver_sql(
        f"CREATE TEMP TABLE IF NOT EXISTS {_STAGING} (line BIGINT NOT NULL, src BIGINT NOT NULL,"
        " action BIGINT NOT NULL, dst BIGINT NOT NULL, q DOUBLE PRECISION NOT NULL,"
        " reward DOUBLE PRECISION, visits BIGINT NOT NULL)"
    )
    conn.exec_driver_sql(f"DELETE FROM {_STAGING}")


def stage_edges(conn: Connection, rows: Sequence[tuple[Any, ...]]) -> None:
    """Add ``(line, src, action, dst, q, reward, visits)`` rows to the staging table."""
    p = _p(conn)
    _cursor_executemany(
        conn, f"INSERT INTO {_STAGING} VALUES ({p}, {p}, {p}, {p}, {p}, {p}, {p})", rows
    )


def staged_self_contradiction(conn: Connection) -> tuple[int, int, int, int, int, int] | None:
    """The first staged ``(src, action)`` given two different ``dst``: ``(line, src, action,
    dst, earlier line, earlier dst)`` of its first contradicting line, or ``None``."""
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
    return int(line), int(key[0]), int(key[1]), int(dst), int(first_line), int(first_dst)


def staged_contradiction(conn: Connection, model_id: int) -> tuple[int, int, int, int, int] | None:
    """The first staged line whose ``dst`` contradicts the model's stored edge:
    ``(line, src, action, dst, stored dst)``, or ``None``."""
    p = _p(conn)
    row = conn.exec_driver_sql(
        f"SELECT s.line, s.src, s.action, s.dst, e.dst FROM {_STAGING} s"
        f" JOIN edges e ON e.model_id = {p} AND e.src = s.src AND e.action = s.action"
        " WHERE e.dst <> s.dst ORDER BY s.line LIMIT 1",
        (model_id,),
    ).first()
    return None if row is None else (int(row[0]), int(row[1]), int(row[2]), int(row[3]),
                                     int(row[4]))


def merge_staged(conn: Connection, model_id: int) -> None:
    """Upsert the staged rows into the model's edges; of a key staged twice the last line
    wins (values are absolute). The caller has checked contradictions."""
    p = _p(conn)
    repeated = conn.exec_driver_sql(
        f"SELECT 1 FROM {_STAGING} GROUP BY src, action HAVING COUNT(*) > 1 LIMIT 1"
    ).first()
    last_only = (
        f" AND line IN (SELECT MAX(line) FROM {_STAGING} GROUP BY src, action)"
        if repeated else ""
    )
    # `WHERE TRUE` keeps SQLite's parser from reading ON CONFLICT as a join constraint.
    conn.exec_driver_sql(
        "INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
        f" SELECT {p}, src, action, dst, q, reward, visits FROM {_STAGING}"
        f" WHERE TRUE{last_only} ORDER BY line"
        " ON CONFLICT (model_id, src, action) DO UPDATE"
        " SET q = excluded.q, reward = excluded.reward, visits = excluded.visits",
        (model_id,),
    )


_EDGE_SELECT = "SELECT e.src, e.action, e.dst, e.q, {reward}, e.visits FROM edges e"
_NULL_REWARD = {"sqlite": "IFNULL(e.reward, 1e999)", "postgresql": "COALESCE(e.reward, 'Infinity')"}
"""A NULL reward comes back as +inf (a stored reward is always finite) so that rows stay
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


def load_edges(
    session: Session, model_id: int, gamma: float, start: int | None = None,
    meta: TermMeta | None = None,
) -> ModelEdges:
    """One model's edges; with ``start``, only those it reaches, by one recursive query.

    Rows are read through the driver's own cursor into numpy a chunk at a time: building a
    Row object per edge would cost more than the database's own work.
    """
    dialect = session.get_bind().dialect.name
    p = _placeholder(session)
    reward = _NULL_REWARD.get(dialect, _NULL_REWARD["postgresql"])
    params: tuple[int, ...]
    if start is None:
        sql, params = _WHOLE_MODEL.format(p=p, reward=reward), (model_id,)
    else:
        sql, params = _REACHABLE.format(p=p, reward=reward), (start, model_id, model_id)
    cursor = session.connection().connection.cursor()
    try:
        cursor.execute(sql, params)
        chunks = []
        while rows := cursor.fetchmany(_FETCH_ROWS):
            flat = np.fromiter(chain.from_iterable(rows), dtype=np.float64, count=6 * len(rows))
            chunks.append(flat.reshape(-1, 6))
    finally:
        cursor.close()
    table = np.concatenate(chunks) if chunks else np.empty((0, 6))
    as_int = table[:, [0, 1, 2, 5]].astype(np.int64)
    rewards = np.ascontiguousarray(table[:, 4])
    rewards[np.isposinf(rewards)] = np.nan
    return ModelEdges(
        src=as_int[:, 0], action=as_int[:, 1], dst=as_int[:, 2],
        q=np.ascontiguousarray(table[:, 3]), reward=rewards, visits=as_int[:, 3], gamma=gamma,
        meta=meta or TermMeta(model_id=model_id, gamma=gamma),
    )
