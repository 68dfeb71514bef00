"""CPU-heavy parsing in a child process, so that it cannot stall the event loop.

A worker thread is not enough for it: a JSON parser (orjson, the stdlib's) holds the GIL for
the whole of one call, and a Q-table of tens of MiB is seconds of one call, during which the
event loop answers nothing — not even ``/health``. One child process per server process
parses such bodies instead; the caller's thread waits on it with the GIL released. The child
is started on first use (``forkserver``: never a fork of a process running threads) and
stopped with the app.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import ParamSpec, TypeVar

from app.service.errors import QstoreError

P = ParamSpec("P")
T = TypeVar("T")

_lock = threading.Lock()
_pool: ProcessPoolExecutor | None = None


class ParserGone(QstoreError):
    status = 503
    title = "Service unavailable"
    headers = {"Retry-After": "1"}  # noqa: RUF012 - read only


def run(fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)`` in the child process (blocking: call it from a worker
    thread). ``fn`` and its arguments and result must pickle; so do its exceptions, which
    are raised here as they were there."""
    global _pool
    with _lock:
        if _pool is None:
            _pool = ProcessPoolExecutor(max_workers=1,
                                        mp_context=multiprocessing.get_context("forkserver"))
        pool = _pool
    try:
        return pool.submit(fn, *args, **kwargs).result()
    except BrokenProcessPool as exc:  # the child died (killed, out of memory): start anew
        with _lock:
            if _pool is pool:
                _pool = None
        pool.shutdown(wait=False)
        raise ParserGone("the parser process stopped while it read this body; retry "
                         "shortly") from exc


def shutdown() -> None:
    global _pool
    with _lock:
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)
