"""How the process's allocator treats the memory a compose frees (glibc's malloc).

A cold compose allocates and frees its arrays anew each time (at 10⁶ edges a term, ≈ 80 MB
of them). By default glibc hands most of it back to the kernel as soon as it is freed —
blocks past its mmap threshold are unmapped, a thread's arena drops each heap it empties —
so the next compose faults every page in again: ≈ 20 000 page faults and 50–70 ms of kernel
time at 10⁶ edges a term, a quarter of the compose's CPU, and two compose threads fault
pages into one address space at once (in a fresh thread's arena, its heaps growing, 2–3× the
kernel time). :func:`keep_freed_memory` tunes it instead: one arena for every thread (what
one compose thread frees, the next compose reuses, on whichever thread it runs); blocks up to
:data:`LARGEST_HEAP_BLOCK` from that arena, not mapped one by one; its free top given back
only once it grows past ``keep`` bytes (and then whole). Larger blocks (a graph of 4·10⁶
edges and more) are still mapped and unmapped each time.
"""

from __future__ import annotations

import ctypes
import logging

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8
LARGEST_HEAP_BLOCK = 32 * 2**20
"""glibc's largest mmap threshold on 64 bits (half its per-thread heap): a larger one is
refused."""


def _glibc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 - glibc's own symbol: musl has a no-op mallopt
    except (OSError, AttributeError):
        return None
    return libc


def keep_freed_memory(keep: int) -> bool:
    """Tune glibc's malloc so that freed memory stays mapped for reuse, up to ``keep`` bytes
    of free space at the top of the heap (``0``: leave its defaults). Returns whether it took
    (``False`` on another C library). Set before the threads that compose are started: a
    thread that has allocated keeps the arena it has."""
    libc = _glibc() if keep > 0 else None
    if libc is None:
        return False
    mallopt = libc.mallopt
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    took = all(mallopt(param, value) == 1 for param, value in (
        (M_ARENA_MAX, 1), (M_MMAP_THRESHOLD, LARGEST_HEAP_BLOCK),
        (M_TRIM_THRESHOLD, min(keep, 2**31 - 1))))
    if not took:
        log.warning("glibc refused a malloc setting; freed memory is returned as by default")
    return took


def give_back() -> bool:
    """Give every free page of the heap back to the kernel (glibc's ``malloc_trim``): what a
    forked child does first, whose parent's freed heap it would otherwise reuse a
    copy-on-write fault at a time (a page copied, where a fresh one is only zeroed)."""
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim.argtypes, libc.malloc_trim.restype = (ctypes.c_size_t,), ctypes.c_int
    libc.malloc_trim(0)
    return True
