"""The env aggregate's SQL: registering, finding and listing envs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.service.errors import Conflict
from app.service.store.tables import Env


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
