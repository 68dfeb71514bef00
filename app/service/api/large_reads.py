"""Large reads (a page of edges or of models, an env) run a few at a time, each in a thread.

Each such read holds the GIL for most of its work (the driver's rows, the JSON), and the event
loop, which answers ``/health`` and ``/ready``, needs the GIL too: with every one of the 40
worker threads building a page, the loop waited on each of them in turn (issue 18). A read
waits for one of ``QSTORE_LARGE_READS`` slots (one by default) on the event loop, holding no
thread, no connection and no GIL; past ``QSTORE_DB_POOL_TIMEOUT`` of waiting it is a 503 with
``Retry-After``, as a wait for a pooled connection is.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TypeVar

from anyio import to_thread
from fastapi import Request

from app.service.config import Settings
from app.service.errors import Unavailable

T = TypeVar("T")


class LargeReads:
    def __init__(self, settings: Settings) -> None:
        self.slots = asyncio.Semaphore(settings.large_reads)
        self.wait = settings.db_pool_timeout

    async def run(self, read: Callable[[], T]) -> T:
        """``read()`` in a worker thread once a slot is free."""
        try:
            async with asyncio.timeout(self.wait):
                await self.slots.acquire()
        except TimeoutError:
            error = Unavailable(f"more large reads are running and waiting than this server "
                                f"serves within {self.wait:g} s; retry shortly",
                                limit="large_reads")
            error.headers = {"Retry-After": "1"}
            raise error from None
        try:
            return await to_thread.run_sync(read)
        finally:
            self.slots.release()


async def large_read(request: Request, read: Callable[[], T]) -> T:
    reads: LargeReads = request.app.state.large_reads
    return await reads.run(read)
