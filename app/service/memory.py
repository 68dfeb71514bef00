"""How the process's allocator treats the memory a compose frees (glibc's malloc).

A cold compose allocates and frees its arrays anew each time (at 10⁶ edges a term, ≈ 80 MB
of them; at 10⁷, ≈ 1.4 GB). By default glibc hands most of it back to the kernel as soon as
it is freed — blocks past its mmap threshold are unmapped, a thread's arena drops each heap it
empties — so the next compose faults every page in again: at 10⁶ edges a term ≈ 20 000 page
faults, 50–70 ms of kernel time and a quarter of the compose's CPU; at 10⁷ ≈ 220 000 faults,
0.67 of 2.4 s. Two compose threads fault pages into one address space at once, and pay for it
twice over (1.0 s of kernel time each at 10⁷; huge pages make it worse, 1.7 s: both threads
zero and compact 2 MiB pages under the same locks). :func:`keep_freed_memory` tunes it
instead: one arena for every thread (what one compose thread frees, the next compose reuses,
on whichever thread it runs); every block from that arena's heap, none mapped on its own; the
heap's free top given back only once it grows past ``keep`` bytes (two concurrent composes of
10⁷ edges a term free ≈ 2.8 GB: the service's default keeps all of it). A
:class:`GiveBackWhenIdle` pool gives the rest back (:func:`give_back`) once no compose has run
for a while, so that a burst's memory does not stay the process's for good.
"""

from __future__ import annotations

import ctypes
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
M_ARENA_MAX = -8
LARGEST_KEEP = 2**31 - 1
"""glibc takes the trim threshold as a C ``int``: a larger ``keep`` keeps all of it (glibc's
``-1``: the heap's top is never trimmed, only given back by :func:`give_back`)."""


def _glibc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 - glibc's own symbol: musl has a no-op mallopt
    except (OSError, AttributeError):
        return None
    return libc


def keep_freed_memory(keep: int) -> bool:
    """Tune glibc's malloc so that freed memory stays mapped for reuse, up to ``keep`` bytes
    of free space at the top of the heap (past :data:`LARGEST_KEEP`: all of it; ``0``: leave
    its defaults). Returns whether it took (``False`` on another C library). Set before the
    threads that compose are started: a thread that has allocated keeps the arena it has."""
    libc = _glibc() if keep > 0 else None
    if libc is None:
        return False
    mallopt = libc.mallopt
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # no block mapped on its own (glibc's largest mmap threshold, 32 MiB, is a 10⁷-edge
    # graph's smallest column): the heap grows by brk, and what it frees in the middle stays
    # for the next compose until :func:`give_back`
    took = all(mallopt(param, value) == 1 for param, value in (
        (M_ARENA_MAX, 1), (M_MMAP_MAX, 0),
        (M_TRIM_THRESHOLD, keep if keep <= LARGEST_KEEP else -1)))
    if not took:
        log.warning("glibc refused a malloc setting; freed memory is returned as by default")
    return took


def give_back() -> bool:
    """Give every free page of the heap back to the kernel (glibc's ``malloc_trim``): what an
    idle service does (:class:`GiveBackWhenIdle`)."""
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim.argtypes, libc.malloc_trim.restype = (ctypes.c_size_t,), ctypes.c_int
    libc.malloc_trim(0)
    return True


class GiveBackWhenIdle(ThreadPoolExecutor):
    """A thread pool that gives the process's free memory back (:func:`give_back`) once none
    of its jobs has run for ``idle`` seconds (``0``: never): composes back to back reuse what
    the last one freed, and a service that has stopped composing does not keep a burst's
    gigabytes."""

    def __init__(self, max_workers: int, idle: float, thread_name_prefix: str = "") -> None:
        super().__init__(max_workers, thread_name_prefix=thread_name_prefix)
        self._idle = idle
        self._lock = threading.Lock()
        self._running = 0
        self._timer: threading.Timer | None = None
        self._closed = False
        self.given_back = 0
        """How many times it has given the memory back (what its tests watch)."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        with self._lock:
            self._running += 1
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
        try:
            future = super().submit(fn, *args, **kwargs)
        except BaseException:
            self._done()
            raise
        # on completion or on a cancel before it ran (a request whose client went away)
        future.add_done_callback(lambda _: self._done())
        return future

    def _done(self) -> None:
        with self._lock:
            self._running -= 1
            if self._running == 0 and self._idle > 0 and not self._closed:
                self._timer = threading.Timer(self._idle, self._give_back_if_idle)
                self._timer.daemon = True
                self._timer.start()

    def _give_back_if_idle(self) -> None:
        with self._lock:  # a job submitted since the timer fired keeps the memory
            if self._running or self._timer is not threading.current_thread():
                return
            self._timer = None
        # outside the lock: a trim of gigabytes takes a while, and submit must not wait on it
        if give_back():
            self.given_back += 1

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
        super().shutdown(wait, cancel_futures=cancel_futures)
