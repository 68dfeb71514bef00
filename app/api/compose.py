from __future__ import annotations

from fastapi import APIRouter, Response

from app.api.deps import CacheDep, SessionDep, SettingsDep
from app.compose import compose as run_compose
from app.schemas import ComposeRequest, ComposeResponse

router = APIRouter(tags=["compose"])


@router.post("/compose", response_model=ComposeResponse)
def compose(
    body: ComposeRequest, session: SessionDep, cache: CacheDep, settings: SettingsDep
) -> Response:
    """A policy for ``Σ w_i r_i`` from the stored models, without training."""
    # Serialized here: FastAPI would validate the model we built once more, in another
    # thread hop, on the path whose latency qstore is measured by.
    result = run_compose(session, cache, body, settings)
    return Response(result.model_dump_json(by_alias=True), media_type="application/json")
