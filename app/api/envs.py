from __future__ import annotations

from collections import defaultdict
from typing import Annotated, Literal
from urllib.parse import quote

from fastapi import APIRouter, Query, Response, status
from pydantic import Field

from app.api.deps import SessionDep, SettingsDep, WriteSessionDep
from app.api.docs import example_content, problems
from app.errors import Invalid, NotFound
from app.schemas import (
    ENV_EXAMPLE,
    MAX_INT32,
    MAX_INT64,
    EnvCreate,
    EnvOut,
    Subgraph,
    SubgraphEdge,
    SubgraphLabel,
    SubgraphModel,
    SubgraphNode,
)
from app.store import catalog
from app.store import repository as repo
from app.store.tables import Env

router = APIRouter(prefix="/envs", tags=["envs"])


def require_env(session: SessionDep, name: str) -> Env:
    env = repo.get_env(session, name)
    if env is None:
        raise NotFound(f"no env named {name!r}", env=name)
    return env


@router.post("", status_code=status.HTTP_201_CREATED, responses=problems(409, 422))
def create_env(body: EnvCreate, session: WriteSessionDep, response: Response) -> EnvOut:
    """Register an env; 409 if the name is taken."""
    env = repo.create_env(session, **body.model_dump())
    # before the commit: nothing may fail between it and the answer
    response.headers["Location"] = f"/envs/{quote(env.name, safe='')}"
    session.commit()
    return EnvOut.model_validate(env)


@router.get("", responses={200: example_content([ENV_EXAMPLE])})
def list_envs(session: SessionDep) -> list[EnvOut]:
    return [EnvOut.model_validate(e) for e in repo.list_envs(session)]


@router.get("/{name}", responses=problems(404))
def get_env(name: str, session: SessionDep) -> EnvOut:
    return EnvOut.model_validate(require_env(session, name))


@router.get("/{name}/subgraph", responses=problems(404, 422))
def subgraph(
    name: str,
    session: SessionDep,
    settings: SettingsDep,
    start: Annotated[int | None, Query(ge=0, le=MAX_INT64)] = None,
    depth: Annotated[int, Query(ge=0, le=MAX_INT32)] = 3,
    model: Annotated[list[Annotated[int, Field(ge=1, le=MAX_INT32)]] | None,
                     Query(description="only these models (repeat it)")] = None,
    task: str | None = None,
    status: Literal["training", "ready"] | None = None,
) -> Subgraph:
    """The union graph of the env's models (all, or those filtered) that ``start`` (default:
    the env's) reaches within ``depth`` steps, every model's ⟨task, action, q⟩ on each edge:
    the paper's Fig. 2 as JSON. Past ``QSTORE_MAX_SUBGRAPH_EDGES`` labels or
    ``QSTORE_MAX_SUBGRAPH_DEPTH`` steps it refuses (422): lower ``depth`` or filter the
    models."""
    if depth > settings.max_subgraph_depth:
        raise Invalid(f"depth {depth} exceeds this server's limit of "
                      f"{settings.max_subgraph_depth} steps", limit="max_subgraph_depth",
                      field="depth")
    env = require_env(session, name)
    origin = env.start if start is None else start
    if origin >= env.n_states:
        raise Invalid(f"start {origin} is out of range 0..{env.n_states - 1}", field="start")
    models = catalog.env_models(session, env.id, task=task, status=status, ids=model)
    try:
        reached = catalog.reach(session, [m.id for m in models], int(origin), depth,
                                settings.max_subgraph_edges)
    except catalog.TooManyEdges as exc:
        raise Invalid(
            f"the subgraph holds more than {exc.edges} edge labels within {exc.depth} steps, "
            "this server's limit: lower depth or name fewer models",
            limit="max_subgraph_edges", field="depth",
        ) from exc
    by_id = {m.id: m for m in models}
    names = env.action_names
    grouped: dict[tuple[int, int], list[SubgraphLabel]] = defaultdict(list)
    for m, s, a, d, q, r, v in sorted(reached.edges, key=lambda e: (e[1], e[3], e[0], e[2])):
        grouped[(s, d)].append(SubgraphLabel(
            model=m, task=by_id[m].task, version=by_id[m].version, action=a,
            action_name=names[a] if names and a < len(names) else None, q=q, reward=r,
            visits=v))
    goals = set(env.goals)
    return Subgraph(
        env=env.name, start=int(origin), depth=depth,
        models=[SubgraphModel(id=m.id, task=m.task, version=m.version,
                              status=m.status)
                for m in models],
        nodes=[SubgraphNode(state=s, depth=d, goal=s in goals)
               for s, d in sorted(reached.depth_of.items(), key=lambda x: (x[1], x[0]))],
        edges=[SubgraphEdge(src=s, dst=d, labels=labels) for (s, d), labels in grouped.items()],
    )
