from __future__ import annotations

import asyncio
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import APIRouter, Query, Request, Response, status
from pydantic import Field, ValidationError
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app.contract.common import MAX_INT32, MAX_INT64
from app.contract.envs import (
    ENV_EXAMPLE,
    EnvCreate,
    EnvOut,
    Subgraph,
    SubgraphEdge,
    SubgraphLabel,
    SubgraphModel,
    SubgraphNode,
)
from app.envs import registry
from app.service.api.deps import SessionDep, SessionFactoryDep, SettingsDep
from app.service.api.docs import example_content, problems
from app.service.api.large_reads import large_read
from app.service.api.render import json_bytes
from app.service.errors import Conflict, Invalid, NotFound
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store.db import IMMEDIATE
from app.service.store.tables import Env

router = APIRouter(prefix="/envs", tags=["envs"])


def require_env(session: SessionDep, name: str) -> Env:
    env = env_repo.get_env(session, name)
    if env is None:
        raise NotFound(f"no env named {name!r}", env=name)
    return env


def _built_fields(body: EnvCreate, max_states: int) -> dict[str, Any]:
    """An env of a registered kind given without its shape: the server builds it (slow for a
    large enumeration: this runs in a worker thread, before any transaction opens) and fills
    in what the request left out."""
    assert body.kind is not None
    try:
        refused = registry.server_refuses(body.kind, body.params)
        if refused is not None:
            raise Invalid(refused, field="params")
        built = registry.build(body.kind, body.params, max_states)
    except registry.EnvBuildError as exc:
        raise Invalid(str(exc), **exc.extra) from exc
    mdp = built.model
    given = body.model_fields_set
    if built.stochastic and "dynamics" in given and body.dynamics == "deterministic":
        raise Invalid(f"this env is stochastic (up to {built.outcomes.max_successors} "
                      "successors per state-action pair), not deterministic", field="dynamics")
    fields = body.model_dump()
    fields.update(
        dynamics="stochastic" if built.stochastic else body.dynamics,
        n_states=mdp.n_states, n_actions=mdp.n_actions, params=dict(mdp.params),
        reward_names=list(built.reward_names) if body.reward_names is None
        else body.reward_names,
        action_names=list(mdp.action_names) if body.action_names is None else body.action_names,
        start=body.start if "start" in given else mdp.start,
        goals=body.goals if "goals" in given else mdp.goals.tolist(),
        horizon=body.horizon if "horizon" in given else mdp.horizon,
    )
    try:
        return EnvCreate.model_validate(fields).model_dump()
    except ValidationError as exc:
        first = exc.errors()[0]
        raise Invalid(f"the built env: {first['msg']}",
                      field=".".join(str(p) for p in first["loc"]) or None) from exc


def _refuse_taken(sessions: sessionmaker[Session], name: str) -> None:
    """409 for a taken name before anything is built (the insert's own check still decides a
    race between two requests)."""
    with sessions() as session:
        if env_repo.get_env(session, name) is not None:
            raise Conflict(f"an env named {name!r} exists already", name=name)


def _insert(sessions: sessionmaker[Session], fields: dict[str, Any], response: Response
            ) -> EnvOut:
    with sessions() as session:
        session.connection(execution_options={IMMEDIATE: True})
        env = env_repo.create_env(session, **fields)
        out = EnvOut.model_validate(env)
        # before the commit: nothing may fail between it and the answer
        response.headers["Location"] = f"/envs/{quote(out.name, safe='')}"
        session.commit()
    return out


@router.post("", status_code=status.HTTP_201_CREATED, responses=problems(409, 422))
async def create_env(body: EnvCreate, request: Request, settings: SettingsDep,
                     response: Response) -> EnvOut:
    """Register an env; 409 if the name is taken (before anything is built). An env of a
    registered ``kind`` (``grid``, ``query``, ``gymnasium``, ``mo-gymnasium``) may omit
    ``n_states`` and ``n_actions``: the server builds its model from ``params`` and fills in
    its shape, action names, start, goals, horizon and reward components (those given win,
    the shape's excepted). ``{"kind": "mo-gymnasium", "params": {"id":
    "deep-sea-treasure-v0"}}`` reads the env's dynamics (its ``P`` table, or by stepping it);
    422 for an unknown id (listing close matches), an unsupported space, stochastic dynamics
    or more states than ``QSTORE_MAX_ENV_STATES``."""
    sessions: sessionmaker[Session] = request.app.state.sessions
    await run_in_threadpool(_refuse_taken, sessions, body.name)
    if body.n_states is None:
        if not registry.is_known(body.kind):
            raise Invalid(f"{body.kind!r} is not a registered env kind, so n_states and "
                          f"n_actions are needed; the kinds are "
                          f"{', '.join(registry.kind_names())}", field="kind")
        # a build may enumerate an env for a minute: on its own thread, not the event
        # loop's nor the small threads every read shares
        pool: ThreadPoolExecutor = request.app.state.env_build_pool
        fields = await asyncio.wrap_future(
            pool.submit(_built_fields, body, settings.max_env_states))
    else:
        fields = body.model_dump()
    return await run_in_threadpool(_insert, sessions, fields, response)


@router.get("", responses={200: example_content([ENV_EXAMPLE])})
def list_envs(session: SessionDep) -> list[EnvOut]:
    return [EnvOut.model_validate(e) for e in env_repo.list_envs(session)]


@router.get("/{name}", response_model=EnvOut, responses=problems(404, 503))
async def get_env(name: str, request: Request, sessions: SessionFactoryDep) -> Response:
    # an env may list hundreds of thousands of goals: a large read (app/service/api/large_reads.py)
    def read() -> Response:
        with sessions() as session:  # back to the pool before the answer is rendered and sent
            env = EnvOut.model_validate(require_env(session, name))
        return json_bytes(env)

    return await large_read(request, read)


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
    models = model_repo.env_models(session, env.id, task=task, status=status, ids=model)
    try:
        reached = edge_repo.reach(session, [m.id for m in models], int(origin), depth,
                                settings.max_subgraph_edges)
    except edge_repo.TooManyEdges as exc:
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
