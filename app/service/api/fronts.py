from __future__ import annotations

from fastapi import APIRouter, Response

from app.contract.fronts import FrontRequest, FrontResponse
from app.service.api.deps import CacheDep, SessionDep, SettingsDep
from app.service.api.docs import problems
from app.service.front import front as run_front

router = APIRouter(tags=["compose"])


@router.post("/front", response_model=FrontResponse, responses=problems(404, 409, 422, 503))
def front(
    body: FrontRequest, session: SessionDep, cache: CacheDep, settings: SettingsDep
) -> Response:
    """The Pareto front or the convex coverage set of the terms' returns over the stored
    graph, each point with its path, and the front's hypervolume, EUM and sparsity."""
    result = run_front(session, cache, body, settings)
    return Response(result.model_dump_json(by_alias=True), media_type="application/json")
