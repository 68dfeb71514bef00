"""Large reads take one of a few slots; past the wait, a 503 with Retry-After."""

from __future__ import annotations

import asyncio
import threading

import pytest

from app.service.api.large_reads import LargeReads
from app.service.config import Settings
from app.service.errors import Unavailable


def test_a_read_past_the_slots_waits_then_gets_a_503():
    reads = LargeReads(Settings(large_reads=1, db_pool_timeout=0.2))
    release = threading.Event()
    running: list[str] = []

    def slow() -> str:
        running.append("slow")
        release.wait(5)
        return "slow"

    def fast() -> str:
        running.append("fast")
        return "fast"

    async def main() -> None:
        first = asyncio.create_task(reads.run(slow))
        await asyncio.sleep(0.05)
        with pytest.raises(Unavailable) as refused:
            await reads.run(fast)  # the one slot is held past db_pool_timeout
        assert refused.value.headers == {"Retry-After": "1"}
        assert refused.value.extra == {"limit": "large_reads"}
        waiting = asyncio.create_task(reads.run(fast))
        await asyncio.sleep(0.05)
        assert running == ["slow"]  # waits for the slot, not in a thread
        release.set()
        assert await first == "slow"
        assert await waiting == "fast"

    # on a loop of its own thread: a test before it on the same xdist worker may leave a loop
    # running on this one (Playwright's sync API does), and asyncio.run refuses to nest
    failed: list[BaseException] = []

    def run() -> None:
        try:
            asyncio.run(main())
        except BaseException as exc:  # raised below, in the test's thread
            failed.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    thread.join(30)
    assert not thread.is_alive()
    if failed:
        raise failed[0]
    assert running == ["slow", "fast"]
