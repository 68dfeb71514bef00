from __future__ import annotations

from fastapi import APIRouter, Response, status

from app.api.deps import SessionDep, WriteSessionDep
from app.errors import NotFound
from app.schemas import EnvCreate, EnvOut
from app.store import repository as repo
from app.store.tables import Env

router = APIRouter(prefix="/envs", tags=["envs"])


def require_env(session: SessionDep, name: str) -> Env:
    env = repo.get_env(session, name)
    if env is None:
        raise NotFound(f"no env named {name!r}", env=name)
    return env


@router.post("", status_code=status.HTTP_201_CREATED)
def create_env(body: EnvCreate, session: WriteSessionDep, response: Response) -> EnvOut:
    """Register an env; 409 if the name is taken."""
    env = repo.create_env(session, **body.model_dump())
    session.commit()
    response.headers["Location"] = f"/envs/{env.name}"
    return EnvOut.model_validate(env)


@router.get("")
def list_envs(session: SessionDep) -> list[EnvOut]:
    return [EnvOut.model_validate(e) for e in repo.list_envs(session)]


@router.get("/{name}")
def get_env(name: str, session: SessionDep) -> EnvOut:
    return EnvOut.model_validate(require_env(session, name))
