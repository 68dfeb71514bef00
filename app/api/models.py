from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Request, Response, status

from app.api.deps import CacheDep, EngineDep, SessionDep, SettingsDep, WriteSessionDep
from app.api.envs import require_env
from app.errors import Conflict, NotFound, QstoreError
from app.schemas import MAX_INT32, IngestResult, ModelCreate, ModelOut
from app.store import repository as repo
from app.store.ingest import ingest
from app.store.tables import Env, Model

router = APIRouter(tags=["models"])
NDJSON = "application/x-ndjson"
ModelId = Annotated[int, Path(ge=1, le=MAX_INT32)]


class UnsupportedMediaType(QstoreError):
    status = 415
    title = "Unsupported media type"


def model_out(model: Model, env: Env, n_edges: int) -> ModelOut:
    return ModelOut(
        id=model.id, env=env.name, task=model.task, algorithm=model.algorithm,
        gamma=model.gamma, alpha=model.alpha, episodes=model.episodes, seed=model.seed,
        version=model.version, status=model.status,
        revision=model.revision, n_edges=n_edges, created_at=model.created_at,
        sealed_at=model.sealed_at,
    )


def _require_model(session: SessionDep, model_id: int) -> tuple[Model, Env]:
    found = repo.get_model(session, model_id)
    if found is None:
        raise NotFound(f"no model with id {model_id}", model=model_id)
    return found


@router.post("/envs/{name}/models", status_code=status.HTTP_201_CREATED)
def create_model(
    name: str, body: ModelCreate, session: WriteSessionDep, response: Response
) -> ModelOut:
    """Start a model of a task: the task's next version, status ``training``."""
    env = require_env(session, name)
    model = repo.create_model(session, env, **body.model_dump())
    session.commit()
    response.headers["Location"] = f"/models/{model.id}"
    return model_out(model, env, 0)


@router.post(
    "/models/{model_id}/edges",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {NDJSON: {"schema": {"type": "string"}, "example":
                '{"src": 0, "action": 1, "dst": 8, "q": 1.9, "reward": 1.0, "visits": 3}\n'}},
        }
    },
)
async def post_edges(
    model_id: ModelId, request: Request, engine: EngineDep, cache: CacheDep,
    settings: SettingsDep,
) -> IngestResult:
    """Stream edges in, one JSON object a line; all or nothing, idempotent."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != NDJSON:
        raise UnsupportedMediaType(f"send edges as {NDJSON}, one edge a line; got {media!r}")
    accepted = await ingest(
        engine, model_id, request.stream(), settings.ingest_batch_lines,
        settings.ingest_idle_timeout,
    )
    cache.evict_model(model_id)
    return IngestResult(model=model_id, accepted=accepted)


@router.post("/models/{model_id}/seal")
def seal(model_id: ModelId, session: WriteSessionDep, cache: CacheDep) -> ModelOut:
    """Mark a model ``ready``: it takes no more edges and can be composed."""
    model, env = _require_model(session, model_id)
    if model.status == "ready":
        raise Conflict(f"model {model_id} is sealed already", model=model_id)
    repo.seal_model(session, model)
    session.commit()
    cache.evict_model(model_id)
    return model_out(model, env, repo.count_edges(session, [model_id])[model_id])


@router.get("/models")
def list_models(
    session: SessionDep,
    env: str | None = None,
    task: str | None = None,
    status: Literal["training", "ready"] | None = None,
) -> list[ModelOut]:
    rows = repo.list_models(session, env=env, task=task, status=status)
    counts = repo.count_edges(session, [m.id for m, _ in rows]) if rows else {}
    return [model_out(m, e, counts[m.id]) for m, e in rows]


@router.get("/models/{model_id}")
def get_model(model_id: ModelId, session: SessionDep) -> ModelOut:
    model, env = _require_model(session, model_id)
    return model_out(model, env, repo.count_edges(session, [model_id])[model_id])
