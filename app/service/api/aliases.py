"""Aliases of a task's versions (MLflow-style): ``latest`` is implicit, others are set."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Response, status

from app.contract.aliases import AliasOut
from app.contract.common import ALIAS_PATTERN
from app.contract.models import ModelOut
from app.service.api.deps import SessionDep, WriteSessionDep
from app.service.api.docs import problems
from app.service.api.envs import require_env
from app.service.api.models import ModelId, full_model_out
from app.service.errors import Invalid, NotFound
from app.service.store import aliases as alias_repo
from app.service.store import models as model_repo

router = APIRouter(tags=["aliases"])
AliasPath = Annotated[str, Path(min_length=1, max_length=200, pattern=ALIAS_PATTERN)]
TaskPath = Annotated[str, Path(min_length=1, max_length=200, pattern=ALIAS_PATTERN)]


def alias_out(row: alias_repo.AliasRow) -> AliasOut:
    return AliasOut(env=row.env, task=row.task, alias=row.alias, model=row.model_id,
                    version=row.version, status=row.status,
                    updated_at=row.updated_at)


def _not_latest(alias: str) -> None:
    if alias == alias_repo.LATEST:
        raise Invalid("latest is implicit: it always names the task's newest ready version",
                      field="alias")


@router.put("/models/{model_id}/aliases/{alias}", responses=problems(404, 422, 503))
def put_alias(model_id: ModelId, alias: AliasPath, session: WriteSessionDep) -> AliasOut:
    """Point ``alias`` of the model's task at this model, moving it from another version if
    it was set there. ``latest`` is implicit and cannot be set."""
    _not_latest(alias)
    found = model_repo.get_model(session, model_id)
    if found is None:
        raise NotFound(f"no model with id {model_id}", model=model_id)
    model, env = found
    alias_repo.set_alias(session, model, alias)
    session.commit()
    row = next(r for r in alias_repo.list_aliases(session, env, model.task) if r.alias == alias)
    return alias_out(row)


@router.get("/envs/{name}/aliases", responses=problems(404))
def list_aliases(name: str, session: SessionDep, task: str | None = None) -> list[AliasOut]:
    """Every task's ``latest`` and user-set aliases in the env, by task."""
    env = require_env(session, name)
    return [alias_out(r) for r in alias_repo.list_aliases(session, env, task)]


@router.get("/envs/{name}/aliases/{task}/{alias}", responses=problems(404, 422))
def resolve_alias(name: str, task: TaskPath, alias: AliasPath, session: SessionDep) -> ModelOut:
    """The model ``task@alias`` names in the env now."""
    env = require_env(session, name)
    model_id = alias_repo.resolve_refs(session, env.id, [(task, alias)]).get((task, alias))
    found = None if model_id is None else model_repo.get_model(session, model_id)
    if found is None:
        raise NotFound(f"no model {task}@{alias} in env {name!r}", env=name, task=task,
                       alias=alias)
    return full_model_out(session, *found)


@router.delete("/envs/{name}/aliases/{task}/{alias}", status_code=status.HTTP_204_NO_CONTENT,
               responses=problems(404, 422, 503))
def delete_alias(name: str, task: TaskPath, alias: AliasPath,
                 session: WriteSessionDep) -> Response:
    """Remove a user-set alias (the model stays)."""
    _not_latest(alias)
    env = require_env(session, name)
    if not alias_repo.delete_alias(session, env.id, task, alias):
        raise NotFound(f"no alias {task}@{alias} in env {name!r}", env=name, task=task,
                       alias=alias)
    session.commit()
    return Response(status_code=status.HTTP_204_NO_CONTENT)
