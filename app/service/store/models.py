"""The model aggregate's SQL: versions, the training → ready life cycle, revisions, the
columns a compose reads, listing and deletion. Functions take a Session; the caller owns the
transaction."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from app.core.graph import TermMeta
from app.service.errors import Conflict, NotFound
from app.service.store import edges as edge_repo
from app.service.store.db import placeholder
from app.service.store.tables import Env, Model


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
    stochastic: bool
    """Its env's dynamics are stochastic (several successors per ``(s, a)``)."""

    @classmethod
    def from_row(cls, row: Sequence[Any]) -> ModelRef:
        values = dict(zip(_MODEL_REF_COLUMNS, row, strict=True))
        # a JSON column reaches the driver's cursor as text on SQLite, decoded on PostgreSQL
        names = values["components"]
        if isinstance(names, str):
            names = json.loads(names)
        values["components"] = None if names is None else tuple(names)
        values["stochastic"] = values["stochastic"] == "stochastic"
        return cls(**values)

    @property
    def meta(self) -> TermMeta:
        return TermMeta(model_id=self.id, task=self.task, algorithm=self.algorithm,
                        gamma=self.gamma, alpha=self.alpha, episodes=self.episodes,
                        seed=self.seed)


_MODEL_REF_COLUMNS = tuple(f.name for f in fields(ModelRef))
_MODEL_REF_SELECT = tuple("e.dynamics" if c == "stochastic" else f"m.{c}"
                          for c in _MODEL_REF_COLUMNS)


def get_model_refs(session: Session, model_ids: Sequence[int]) -> dict[int, ModelRef]:
    """The models' compose-relevant columns, by one query on the driver's cursor: this is on
    every compose, and building the statement through SQLAlchemy costs more than running it."""
    ids = sorted(set(model_ids))
    if not ids:
        return {}
    p = placeholder(session)
    sql = (f"SELECT {', '.join(_MODEL_REF_SELECT)} FROM models m JOIN envs e ON e.id = m.env_id"
           f" WHERE m.id IN ({', '.join([p] * len(ids))})")
    cursor = session.connection().connection.cursor()
    try:
        cursor.execute(sql, ids)
        rows = cursor.fetchall()
    finally:
        cursor.close()
    return {int(r[0]): ModelRef.from_row(r) for r in rows}


def bump_revision(session: Session, model_id: int) -> None:
    session.execute(
        update(Model).where(Model.id == model_id).values(revision=Model.revision + 1)
    )


def seal_model(session: Session, model: Model) -> None:
    model.status = "ready"
    model.sealed_at = datetime.now(UTC)
    model.revision = model.revision + 1
    model.n_edges = edge_repo.count_edges(session, [model.id])[model.id]
    session.flush()


def edge_counts(session: Session, models: Sequence[Model]) -> dict[int, int]:
    """Each model's edges: a sealed model's as counted at its seal, a training model's
    counted now (in one query for all of them)."""
    counts = {m.id: m.n_edges for m in models if m.n_edges is not None}
    live = [m.id for m in models if m.n_edges is None]
    return {**counts, **(edge_repo.count_edges(session, live) if live else {})}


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


def delete_model(session: Session, model_id: int) -> bool:
    """Remove a model; its edges and aliases go with it (``ON DELETE CASCADE``)."""
    result = session.execute(delete(Model).where(Model.id == model_id))
    return bool(result.rowcount)  # type: ignore[attr-defined]
