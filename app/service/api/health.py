from __future__ import annotations

import logging

from fastapi import APIRouter
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from app.contract.common import Health
from app.service.api.deps import SessionDep
from app.service.errors import Unavailable

router = APIRouter(tags=["health"])
log = logging.getLogger(__name__)


@router.get("/health")
def health(session: SessionDep) -> Health:
    """Liveness; names the database kind without touching it."""
    return Health(status="ok", database=session.get_bind().dialect.name)


@router.get("/ready")
def ready(session: SessionDep) -> Health:
    """Readiness: the database answers a query; a 503 problem (with ``Retry-After``) when it
    does not, whatever the reason, so that a probe or a load balancer holds traffic back."""
    try:
        session.execute(text("SELECT 1"))
    except DBAPIError as exc:
        log.warning("not ready: the database does not answer: %s", exc.orig)
        error = Unavailable("the database does not answer a query; retry shortly")
        error.headers = {"Retry-After": "1"}
        raise error from exc
    return Health(status="ok", database=session.get_bind().dialect.name)
