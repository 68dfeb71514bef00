from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, Response, status
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app.contract.common import MAX_INT32, MAX_INT64
from app.contract.models import (
    EdgePage,
    IngestResult,
    ModelCreate,
    ModelOut,
    ModelPage,
    QTableJson,
)
from app.service.api import cursors
from app.service.api.deps import (
    CacheDep,
    EngineDep,
    SessionDep,
    SessionFactoryDep,
    SettingsDep,
    WriteSessionDep,
)
from app.service.api.docs import problems
from app.service.api.envs import require_env
from app.service.api.large_reads import large_read
from app.service.api.render import edge_page, json_bytes
from app.service.api.spool import spool
from app.service.compose import simulator
from app.service.config import Settings
from app.service.errors import Conflict, Invalid, NotFound, QstoreError
from app.service.store import aliases as alias_repo
from app.service.store import edges as edge_repo
from app.service.store import models as model_repo
from app.service.store import snapshots
from app.service.store.ingest import ingest
from app.service.store.qtable import MEDIA_TYPES, check_dense_size, parse_table, store_table
from app.service.store.tables import Env, Model

router = APIRouter(tags=["models"])
NDJSON = "application/x-ndjson"
ModelId = Annotated[int, Path(ge=1, le=MAX_INT32)]
StateQuery = Annotated[int | None, Query(ge=0, le=MAX_INT64)]


class UnsupportedMediaType(QstoreError):
    status = 415
    title = "Unsupported media type"


def model_out(model: Model, env: Env, n_edges: int, aliases: list[str] | None = None) -> ModelOut:
    return ModelOut(
        id=model.id, env=env.name, task=model.task, algorithm=model.algorithm,
        gamma=model.gamma, alpha=model.alpha, episodes=model.episodes, seed=model.seed,
        components=model.components, version=model.version, status=model.status,
        revision=model.revision, n_edges=n_edges, created_at=model.created_at,
        sealed_at=model.sealed_at, aliases=aliases or [],
    )


def full_model_out(session: Session, model: Model, env: Env) -> ModelOut:
    """The model as ``GET /models/{id}`` shows it: with its edge count and aliases."""
    return model_out(model, env, model_repo.edge_counts(session, [model])[model.id],
                     alias_repo.aliases_of(session, [model.id])[model.id])


def _require_model(session: Session, model_id: int) -> tuple[Model, Env]:
    found = model_repo.get_model(session, model_id)
    if found is None:
        raise NotFound(f"no model with id {model_id}", model=model_id)
    return found


def _page_limit(limit: int, settings: SettingsDep) -> None:
    if limit > settings.max_page_size:
        raise Invalid(f"limit {limit} exceeds this server's page size limit of "
                      f"{settings.max_page_size}", limit="max_page_size", field="limit")


def _media(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


@router.post("/envs/{name}/models", status_code=status.HTTP_201_CREATED,
             responses=problems(404, 422))
def create_model(
    name: str, body: ModelCreate, session: WriteSessionDep, response: Response
) -> ModelOut:
    """Start a model of a task: the task's next version, status ``training``."""
    env = require_env(session, name)
    model = model_repo.create_model(session, env, **body.model_dump())
    response.headers["Location"] = f"/models/{model.id}"
    session.commit()
    return model_out(model, env, 0)


@router.post(
    "/models/{model_id}/edges",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {NDJSON: {"schema": {"type": "string"}, "example":
                '{"src": 0, "action": 1, "dst": 8, "q": 1.9, "reward": 1.0, "visits": 3}\n'
                '{"src": 8, "action": 0, "dst": 9, "q": 0.9}\n'}},
        }
    },
    responses=problems(400, 404, 408, 409, 413, 415, 422, 503),
)
async def post_edges(
    model_id: ModelId, request: Request, engine: EngineDep, cache: CacheDep,
    settings: SettingsDep,
) -> IngestResult:
    """Stream edges in, one JSON object a line; all or nothing, idempotent. On a stochastic
    env each successor of an ``(s, a)`` is its own line, its ``visits`` the count
    n(s, a, s′) (an integer ≥ 1 that never decreases; counts, not probabilities)."""
    media = _media(request)
    if media != NDJSON:
        raise UnsupportedMediaType(f"send edges as {NDJSON}, one edge a line; got {media!r}")
    body = await spool(request.stream(), settings.max_edges_per_request,
                       settings.max_spool_memory)
    try:
        accepted = await run_in_threadpool(ingest, engine, model_id, body,
                                           settings.ingest_batch_lines)
    finally:
        body.close()
    cache.evict_model(model_id)
    return IngestResult(model=model_id, accepted=accepted)


def _upload(
    sessions: sessionmaker[Session], engine: EngineDep, model_id: int, body: bytes,
    media: str, settings: Settings, seal: bool,
) -> ModelOut:
    with sessions() as session:
        model, env = model_repo.require_training(session, model_id)
        if model.components is not None:
            # a table is q[s][a], and a vector model stores no q: its edges are posted
            raise Invalid(f"model {model_id} has components {model.components}: a Q-table "
                          "holds one q per (s, a), and a vector-reward model stores none; post "
                          f"its edges with \"reward\": [r1, …, rk] to /models/{model_id}/edges",
                          model=model_id)
        if env.dynamics == "stochastic":
            raise Invalid(f"env {env.name!r} is stochastic: a Q-table holds one next_state per "
                          "(s, a) and no counts; post the edges with their counts n(s, a, s') "
                          f"to /models/{model_id}/edges", model=model_id)
    # checked and parsed with no connection held: a table costs CPU, not a pooled connection
    check_dense_size(int(env.n_states), int(env.n_actions), settings.max_qtable_entries)
    mdp = simulator(env)
    table = parse_table(body, media, int(env.n_states), int(env.n_actions),
                        None if mdp is None else mdp.next_state, settings.max_edges_per_request)
    store_table(engine, model_id, table, seal)
    with sessions() as session:
        model, env = _require_model(session, model_id)
        return full_model_out(session, model, env)


@router.put(
    "/models/{model_id}/qtable",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {
                    "schema": {"$ref": "#/components/schemas/QTableJson"},
                    "example": QTableJson.model_config["json_schema_extra"]["examples"][0],  # type: ignore[index]
                },
                "application/octet-stream": {
                    "schema": {"type": "string", "format": "binary"},
                    "example": "<the bytes of numpy.save(f, q) or numpy.savez(f, q=q, "
                               "next_state=next_state, reward=reward)>",
                },
                "application/x-npy": {"schema": {"type": "string", "format": "binary"},
                                      "example": "<the bytes of numpy.save(f, q)>"},
                "application/x-npz": {"schema": {"type": "string", "format": "binary"},
                                      "example": "<the bytes of numpy.savez(f, q=q, "
                                                 "next_state=next_state)>"},
            },
        }
    },
    responses=problems(404, 409, 413, 415, 422, 503),
)
async def put_qtable(
    model_id: ModelId, request: Request, engine: EngineDep, cache: CacheDep,
    settings: SettingsDep, seal: bool = False,
) -> ModelOut:
    """Upload a dense Q-table ``q[s][a]`` as the model's edges, replacing any it had.

    ``.npy`` (``q``; the env must be built in), ``.npz`` (``q``, ``next_state``, optional
    ``reward``) or JSON ``{"q", "next_state", "reward"?}``; ``next_state`` may be left out on a
    built-in env, whose transitions are known. ``next_state[s][a] = -1``: not available
    (skipped). Without rewards the edges store none and the exact composer recovers
    them from the Bellman residual at the model's γ. All or nothing; ``seal=true`` seals the
    model in the same transaction.
    """
    media = _media(request)
    if media not in MEDIA_TYPES:
        raise UnsupportedMediaType(
            f"send the table as {', '.join(MEDIA_TYPES)}; got {media!r}")
    body = await request.body()
    sessions: sessionmaker[Session] = request.app.state.sessions
    out = await run_in_threadpool(_upload, sessions, engine, model_id, body, media, settings,
                                  seal)
    cache.evict_model(model_id)
    if seal:
        await run_in_threadpool(snapshots.store, engine, model_id)
    return out


@router.post("/models/{model_id}/seal", responses=problems(404, 409))
def seal(
    model_id: ModelId, session: WriteSessionDep, engine: EngineDep, cache: CacheDep
) -> ModelOut:
    """Mark a model ``ready``: it takes no more edges and can be composed. Its snapshot (the
    block a compose reads) is written once, after the seal commits."""
    model, env = _require_model(session, model_id)
    if model.status == "ready":
        raise Conflict(f"model {model_id} is sealed already", model=model_id)
    model_repo.seal_model(session, model)
    session.commit()
    cache.evict_model(model_id)
    snapshots.store(engine, model_id)
    return full_model_out(session, model, env)


@router.get("/models", response_model=ModelPage, responses=problems(422, 503))
async def list_models(
    request: Request,
    sessions: SessionFactoryDep,
    settings: SettingsDep,
    env: str | None = None,
    task: str | None = None,
    status: Literal["training", "ready"] | None = None,
    limit: Annotated[int, Query(ge=1)] = 100,
    cursor: Annotated[str | None, Query(max_length=200)] = None,
) -> Response:
    """Models by id, filtered; a page at a time (pass ``next_cursor`` back as ``cursor``)."""
    _page_limit(limit, settings)
    after = None if cursor is None else cursors.decode(cursor, "m", 1)[0]

    def read() -> Response:
        with sessions() as session:  # back to the pool before the page is rendered and sent
            rows = model_repo.page_models(session, env=env, task=task, status=status,
                                          after=after, limit=limit + 1)
            more = len(rows) > limit
            rows = rows[:limit]
            ids = [m.id for m, _ in rows]
            counts = model_repo.edge_counts(session, [m for m, _ in rows])
            aliases = alias_repo.aliases_of(session, ids) if ids else {}
            items = [model_out(m, e, counts[m.id], aliases[m.id]) for m, e in rows]
        return json_bytes(ModelPage(
            items=items, next_cursor=cursors.encode("m", [ids[-1]]) if more else None))

    return await large_read(request, read)


@router.get("/models/{model_id}", responses=problems(404, 422))
def get_model(model_id: ModelId, session: SessionDep) -> ModelOut:
    model, env = _require_model(session, model_id)
    return full_model_out(session, model, env)


@router.delete("/models/{model_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses=problems(404, 422, 503))
def delete_model(model_id: ModelId, session: WriteSessionDep, cache: CacheDep) -> Response:
    """Remove a model with its edges and aliases (sealed or not). Its id is never reused."""
    if model_repo.get_model(session, model_id, lock=True) is None:
        raise NotFound(f"no model with id {model_id}", model=model_id)
    model_repo.delete_model(session, model_id)
    session.commit()
    cache.evict_model(model_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/models/{model_id}/edges", response_model=EdgePage,
            responses=problems(404, 422, 503))
async def list_edges(
    request: Request,
    model_id: ModelId,
    sessions: SessionFactoryDep,
    settings: SettingsDep,
    src: StateQuery = None,
    dst: StateQuery = None,
    limit: Annotated[int, Query(ge=1)] = 1000,
    cursor: Annotated[str | None, Query(max_length=200)] = None,
) -> Response:
    """A model's edges in ``(src, action, dst)`` order, filtered by ``src`` and/or ``dst``; a
    page at a time."""
    _page_limit(limit, settings)
    after = None if cursor is None else cursors.decode(cursor, "e", 3)

    def read() -> Response:
        # the connection goes back to the pool before the page is rendered and sent: a slow
        # client reading a large page holds no connection
        with sessions() as session:
            model, _env = _require_model(session, model_id)
            rows = edge_repo.page_edges(
                session, model_id, bool(model.components), src=src, dst=dst,
                after=None if after is None else (after[0], after[1], after[2]),
                limit=limit + 1)
        last = rows[limit - 1] if len(rows) > limit else None
        return edge_page(model_id, rows[:limit], None if last is None else cursors.encode(
            "e", [last[0], last[1], last[2]]))

    return await large_read(request, read)
