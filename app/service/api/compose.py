from __future__ import annotations

import asyncio

from fastapi import APIRouter, Response

from app.contract.compose import (
    BATCH_RESPONSE_EXAMPLE,
    COMPOSE_RESPONSE_EXAMPLE,
    BatchComposeResponse,
    ComposeResponse,
)
from app.service.api.deps import CacheDep, ComposePoolDep, SessionFactoryDep, SettingsDep
from app.service.api.docs import problems
from app.service.compose import BatchAnswer
from app.service.compose import compose as run_compose
from app.service.nonlinear import compose_nonlinear
from app.service.schemas import ComposeRequest

router = APIRouter(tags=["compose"])


EXAMPLES = {
    "single": {"summary": "terms with weights", "value": COMPOSE_RESPONSE_EXAMPLE},
    "batch": {"summary": "a batch: weights, one result a vector", "value": BATCH_RESPONSE_EXAMPLE},
}


@router.post("/compose", response_model=ComposeResponse | BatchComposeResponse,
             responses={200: {"content": {"application/json": {"examples": EXAMPLES}}},
                        **problems(404, 409, 422, 503)})
async def compose(
    body: ComposeRequest, sessions: SessionFactoryDep, pool: ComposePoolDep, cache: CacheDep,
    settings: SettingsDep,
) -> Response:
    """A policy for ``Σ w_i r_i`` from the stored models, without training; with
    ``weights``, one for every weight vector of the batch."""

    def run() -> bytes | str:
        with sessions() as session:
            # Serialized here: FastAPI would validate the model we built once more, in
            # another thread hop, on the path whose latency qstore is measured by.
            weighted = body.reward is None and body.utility is None
            result = (run_compose if weighted else compose_nonlinear)(
                session, cache, body, settings)
            return result.to_json() if isinstance(result, BatchAnswer) \
                else result.model_dump_json(by_alias=True)

    # On the compose pool, not the event loop's threads: its size bounds how many composes
    # run at once, and everything else keeps its threads and (the kernels release the GIL)
    # its share of the cores.
    content = await asyncio.wrap_future(pool.submit(run))
    return Response(content, media_type="application/json")
