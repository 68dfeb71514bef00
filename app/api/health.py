from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from app.api.deps import SessionDep
from app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health")
def health(session: SessionDep) -> Health:
    """Liveness; names the database kind without touching it."""
    return Health(status="ok", database=session.get_bind().dialect.name)


@router.get("/ready")
def ready(session: SessionDep) -> Health:
    """Readiness: the database answers a query (a 500 problem otherwise)."""
    session.execute(text("SELECT 1"))
    return Health(status="ok", database=session.get_bind().dialect.name)
