"""The alias aggregate's SQL: user-set names of a task's versions, and the implicit
``latest``; resolving ``(task, alias)`` references to model ids."""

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

from app.service.store.db import IN_CHUNK
from app.service.store.tables import Alias, Env, Model

LATEST = "latest"
"""The implicit alias: a task's newest ``ready`` version."""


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
