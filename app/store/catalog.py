"""The model store's catalogue: queries over models and edges, aliases, deletion.

SQL lives here and in :mod:`app.store.repository` (the ingest and compose paths); every value
a user sends reaches the database as a bound parameter, never as SQL text.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import ScalarSelect, and_, delete, func, or_, select, tuple_
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, aliased

from app.store import vectors
from app.store.tables import Alias, Edge, Env, Model

LATEST = "latest"
"""The implicit alias: a task's newest ``ready`` version."""
IN_CHUNK = 500
"""Values per ``IN (…)`` list: well under every database's limit on bound parameters."""


# -- models -----------------------------------------------------------------------------------


def page_models(
    session: Session, *, env: str | None = None, task: str | None = None,
    status: str | None = None, after: int | None = None, limit: int = 100,
) -> list[tuple[Model, Env]]:
    """Models by id, past ``after``, at most ``limit`` of them, with their envs."""
    stmt = select(Model, Env).join(Env, Model.env_id == Env.id).order_by(Model.id).limit(limit)
    if env is not None:
        stmt = stmt.where(Env.name == env)
    if task is not None:
        stmt = stmt.where(Model.task == task)
    if status is not None:
        stmt = stmt.where(Model.status == status)
    if after is not None:
        stmt = stmt.where(Model.id > after)
    return [(m, e) for m, e in session.execute(stmt).all()]


def env_models(
    session: Session, env_id: int, *, task: str | None = None, status: str | None = None,
    ids: Sequence[int] | None = None,
) -> list[Model]:
    """An env's models by id, filtered."""
    stmt = select(Model).where(Model.env_id == env_id).order_by(Model.id)
    if task is not None:
        stmt = stmt.where(Model.task == task)
    if status is not None:
        stmt = stmt.where(Model.status == status)
    if ids is not None:
        stmt = stmt.where(Model.id.in_(sorted(set(ids))))
    return list(session.scalars(stmt).all())


def _newest_ready_version() -> ScalarSelect[Any]:
    """A correlated subquery: the newest ready version of the outer ``Model``'s task."""
    other = aliased(Model)
    return (
        select(func.max(other.version))
        .where(other.env_id == Model.env_id, other.task == Model.task, other.status == "ready")
        .correlate(Model)
        .scalar_subquery()
    )


def aliases_of(session: Session, model_ids: Sequence[int]) -> dict[int, list[str]]:
    """Every alias of each model, ``latest`` first where it is one, then the rest sorted."""
    out: dict[int, list[str]] = defaultdict(list)
    ids = sorted(set(model_ids))
    for i in range(0, len(ids), IN_CHUNK):
        chunk = ids[i:i + IN_CHUNK]
        latest = session.scalars(
            select(Model.id).where(Model.id.in_(chunk), Model.status == "ready",
                                   Model.version == _newest_ready_version())
        ).all()
        for model_id in latest:
            out[model_id].append(LATEST)
        rows = session.execute(
            select(Alias.model_id, Alias.alias).where(Alias.model_id.in_(chunk))
            .order_by(Alias.model_id, Alias.alias)
        ).all()
        for model_id, alias in rows:
            out[int(model_id)].append(str(alias))
    return {m: out.get(m, []) for m in model_ids}


def delete_model(session: Session, model_id: int) -> bool:
    """Remove a model; its edges and aliases go with it (``ON DELETE CASCADE``)."""
    result = session.execute(delete(Model).where(Model.id == model_id))
    return bool(result.rowcount)  # type: ignore[attr-defined]


# -- aliases ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class AliasRow:
    env: str
    task: str
    alias: str
    model_id: int
    version: int
    status: str
    updated_at: datetime | None
    """``None`` for ``latest``, which is never stored."""


def set_alias(session: Session, model: Model, alias: str) -> None:
    """Point ``alias`` of the model's task at it, moving it from another version if it was
    set (one statement: two concurrent moves cannot both insert)."""
    values = {"env_id": model.env_id, "task": model.task, "alias": alias,
              "model_id": model.id, "updated_at": datetime.now(UTC)}
    dialect = session.get_bind().dialect.name
    insert = sqlite_insert if dialect == "sqlite" else pg_insert
    stmt = insert(Alias).values(**values)
    stmt = stmt.on_conflict_do_update(
        index_elements=[Alias.env_id, Alias.task, Alias.alias],
        set_={"model_id": stmt.excluded.model_id, "updated_at": stmt.excluded.updated_at},
    )
    session.execute(stmt)


def delete_alias(session: Session, env_id: int, task: str, alias: str) -> bool:
    result = session.execute(
        delete(Alias).where(Alias.env_id == env_id, Alias.task == task, Alias.alias == alias)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


def list_aliases(session: Session, env: Env, task: str | None = None) -> list[AliasRow]:
    """The env's aliases by task: each task's implicit ``latest`` (if it has a ready version)
    and every user-set one."""
    latest = select(Model).where(
        Model.env_id == env.id, Model.status == "ready", Model.version == _newest_ready_version()
    )
    stored = select(Alias, Model).join(Model, Alias.model_id == Model.id).where(
        Alias.env_id == env.id
    )
    if task is not None:
        latest = latest.where(Model.task == task)
        stored = stored.where(Alias.task == task)
    rows = [AliasRow(env.name, m.task, LATEST, m.id, m.version, m.status, None)
            for m in session.scalars(latest).all()]
    rows += [AliasRow(env.name, a.task, a.alias, m.id, m.version, m.status, a.updated_at)
             for a, m in session.execute(stored).all()]
    rows.sort(key=lambda r: (r.task, r.alias != LATEST, r.alias))
    return rows


def resolve_refs(
    session: Session, env_id: int, refs: Sequence[tuple[str, str]]
) -> dict[tuple[str, str], int]:
    """Model ids of ``(task, alias)`` references within one env; unknown ones are missing."""
    out: dict[tuple[str, str], int] = {}
    wanted = sorted(set(refs))
    latest_tasks = sorted({t for t, a in wanted if a == LATEST})
    if latest_tasks:
        rows = session.execute(
            select(Model.task, func.max(Model.version))
            .where(Model.env_id == env_id, Model.status == "ready", Model.task.in_(latest_tasks))
            .group_by(Model.task)
        ).all()
        versions = [(str(t), int(v)) for t, v in rows]
        if versions:
            found = session.execute(
                select(Model.task, Model.id).where(
                    Model.env_id == env_id,
                    tuple_(Model.task, Model.version).in_(versions),
                )
            ).all()
            out.update({(str(t), LATEST): int(i) for t, i in found})
    named = [(t, a) for t, a in wanted if a != LATEST]
    if named:
        aliased_rows = session.execute(
            select(Alias.task, Alias.alias, Alias.model_id).where(
                Alias.env_id == env_id,
                or_(*(and_(Alias.task == t, Alias.alias == a) for t, a in named)),
            )
        ).all()
        out.update({(str(t), str(a)): int(m) for t, a, m in aliased_rows})
    return out


# -- edges ------------------------------------------------------------------------------------


Reward = float | list[float] | None
"""A stored edge's reward as the API shows it: a vector model's k rewards as a list."""
EdgeRow = tuple[int, int, int, float | None, Reward, int]


def _reward(scalar: float | None, packed: bytes | None) -> Reward:
    return vectors.decode(packed) if packed is not None else scalar


def page_edges(
    session: Session, model_id: int, *, src: int | None = None, dst: int | None = None,
    after: tuple[int, int] | None = None, limit: int = 1000,
) -> list[EdgeRow]:
    """A model's edges ``(src, action, dst, q, reward, visits)`` in ``(src, action)`` order,
    past ``after``, at most ``limit``."""
    stmt = (
        select(Edge.src, Edge.action, Edge.dst, Edge.q, Edge.reward, Edge.rewards, Edge.visits)
        .where(Edge.model_id == model_id)
        .order_by(Edge.src, Edge.action)
        .limit(limit)
    )
    if src is not None:
        stmt = stmt.where(Edge.src == src)
    if dst is not None:
        stmt = stmt.where(Edge.dst == dst)
    if after is not None:
        stmt = stmt.where(tuple_(Edge.src, Edge.action) > tuple_(*after))
    return [(s, a, d, q, _reward(r, packed), v)
            for s, a, d, q, r, packed, v in session.execute(stmt).all()]


class TooManyEdges(Exception):
    def __init__(self, edges: int, depth: int) -> None:
        super().__init__(f"more than {edges} edges within {depth} steps")
        self.edges = edges
        self.depth = depth


@dataclass(frozen=True)
class Reach:
    """What ``start`` reaches within ``depth`` steps over some models' edges: each state's
    distance, and the edges ``(model, src, action, dst, q, reward, visits)`` out of every
    state closer than ``depth``."""

    depth_of: dict[int, int]
    edges: list[tuple[int, int, int, int, float | None, Reward, int]]


def reach(
    session: Session, model_ids: Sequence[int], start: int, depth: int, max_edges: int
) -> Reach:
    """A breadth-first frontier loop (one query per step and chunk of the frontier, on the
    ``(model_id, src, action)`` key); raises :class:`TooManyEdges` past ``max_edges``."""
    depth_of = {start: 0}
    edges: list[tuple[int, int, int, int, float | None, Reward, int]] = []
    frontier = [start]
    ids = sorted(set(model_ids))
    for step in range(depth):
        if not frontier or not ids:
            break
        following: list[int] = []
        for i in range(0, len(frontier), IN_CHUNK):
            rows = session.execute(
                select(Edge.model_id, Edge.src, Edge.action, Edge.dst, Edge.q, Edge.reward,
                       Edge.rewards, Edge.visits)
                .where(Edge.model_id.in_(ids), Edge.src.in_(frontier[i:i + IN_CHUNK]))
            ).all()
            if len(edges) + len(rows) > max_edges:
                raise TooManyEdges(max_edges, step + 1)
            for m, s, a, d, q, r, packed, v in rows:
                edges.append((int(m), int(s), int(a), int(d), None if q is None else float(q),
                              _reward(None if r is None else float(r), packed), int(v)))
                if d not in depth_of:
                    depth_of[int(d)] = step + 1
                    following.append(int(d))
        frontier = sorted(following)
    return Reach(depth_of=depth_of, edges=edges)
