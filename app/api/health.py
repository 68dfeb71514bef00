from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from app.api.deps import SessionDep
from app.errors import Unavailable
from app.schemas import Health

router = APIRouter(tags=["health"])
log = logging.getLogger(__name__)


@router.get("/health")
def health(session: SessionDep) -> Health:
    """Liveness; names the database kind without touching it."""
    return Health(status="ok", database=session.get_bind().dialect.name)


@router.get("/ready")
def ready(session: SessionDep, request: Request) -> Health:
    """Readiness: the database answers a query; a 503 problem (with ``Retry-After``) when it
    does not, whatever the reason, so that a probe or a load balancer holds traffic back.
    ``status`` is ``warming`` while the kernels compile in the background after a start: the
    server answers every request meanwhile, a compose only slower."""
    try:
        session.execute(text("SELECT 1"))
    except DBAPIError as exc:
        log.warning("not ready: the database does not answer: %s", exc.orig)
        error = Unavailable("the database does not answer a query; retry shortly")
        error.headers = {"Retry-After": "1"}
        raise error from exc
    warm = request.app.state.warm.is_set()
    return Health(status="ok" if warm else "warming", database=session.get_bind().dialect.name)
