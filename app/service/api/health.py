"""``/health`` and ``/ready``, answered from the event loop: neither waits for one of the
worker threads that database reads hold, nor for a pooled connection.

``/ready`` asks the database on a connection of its own (outside the pool, which a load may
have taken whole), in a thread of its own; concurrent probes share one query, and a query
that does not answer within ``QSTORE_READY_TIMEOUT`` seconds is a 503.
"""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor

from fastapi import APIRouter, Request
from sqlalchemy import Engine, text
from sqlalchemy.exc import DBAPIError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from app.contract.common import Health
from app.service.config import Settings
from app.service.errors import Unavailable
from app.service.store.db import make_engine

router = APIRouter(tags=["health"])
log = logging.getLogger(__name__)


class Probe:
    """The readiness query: one connection, one thread, one query at a time."""

    def __init__(self, settings: Settings) -> None:
        self.engine: Engine = make_engine(settings.database_url, pool_size=1, max_overflow=0,
                                          pool_timeout=settings.ready_timeout)
        self.timeout = settings.ready_timeout
        self.thread = ThreadPoolExecutor(1, thread_name_prefix="qstore-ready")
        self.running: asyncio.Future[None] | None = None

    def _query(self) -> None:
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    async def check(self) -> None:
        if self.running is None or self.running.done():
            self.running = asyncio.wrap_future(self.thread.submit(self._query))
        async with asyncio.timeout(self.timeout):
            await asyncio.shield(self.running)

    def close(self) -> None:
        self.thread.shutdown(wait=False, cancel_futures=True)
        self.engine.dispose()


def _probe(request: Request) -> Probe:
    probe: Probe = request.app.state.probe
    return probe


def _database(request: Request) -> str:
    engine: Engine = request.app.state.engine
    return engine.dialect.name


@router.get("/health")
async def health(request: Request) -> Health:
    """Liveness; names the database kind without touching it."""
    return Health(status="ok", database=_database(request))


@router.get("/ready")
async def ready(request: Request) -> Health:
    """Readiness: the database answers a query; a 503 problem (with ``Retry-After``) when it
    does not, whatever the reason, so that a probe or a load balancer holds traffic back.
    ``status`` is ``warming`` while the kernels compile in the background after a start: the
    server answers every request meanwhile, a compose only slower."""
    probe = _probe(request)
    try:
        await probe.check()
    except (DBAPIError, PoolTimeout, TimeoutError) as exc:
        reason = getattr(exc, "orig", None) or f"no answer within {probe.timeout:g} s"
        log.warning("not ready: the database does not answer: %s", reason)
        error = Unavailable("the database does not answer a query; retry shortly")
        error.headers = {"Retry-After": "1"}
        raise error from exc
    warm = request.app.state.warm.is_set()
    return Health(status="ok" if warm else "warming", database=_database(request))
