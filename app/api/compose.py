from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import CacheDep, SessionDep
from app.compose import compose as run_compose
from app.schemas import ComposeRequest, ComposeResponse

router = APIRouter(tags=["compose"])


@router.post("/compose")
def compose(body: ComposeRequest, session: SessionDep, cache: CacheDep) -> ComposeResponse:
    """A policy for ``Σ w_i r_i`` from the stored models, without training."""
    return run_compose(session, cache, body)
