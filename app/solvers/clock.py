"""A monotonic clock that compiled code reads without the GIL.

numba has no clock of its own in nopython mode: an ``objmode`` block calling
:func:`time.monotonic` takes the GIL back at every look. :func:`monotonic` calls the C
library's ``clock_gettime(CLOCK_MONOTONIC)`` from the compiled code itself (a vDSO call on
Linux, tens of nanoseconds, no system call and no lock), and caches like any other kernel.
Its origin is not promised to be :func:`time.monotonic`'s: a kernel is handed the seconds it
has left and reads the clock for their end itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, cast

from llvmlite import ir
from numba import types
from numba.core import cgutils as _cgutils
from numba.extending import intrinsic

_CLOCK = time.CLOCK_MONOTONIC
cgutils: Any = _cgutils  # numba's code generation helpers carry no type hints


@intrinsic
def _clock_gettime(typingctx: Any) -> tuple[Any, Any]:
    """Seconds of ``CLOCK_MONOTONIC`` as a float64, by one ``clock_gettime`` call."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i64, f64 = ir.IntType(64), ir.DoubleType()
        timespec = ir.LiteralStructType([i64, i64])  # tv_sec, tv_nsec: time_t and long
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), timespec.as_pointer()])
        clock_gettime = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(clock_gettime, [ir.Constant(ir.IntType(32), _CLOCK), ts])
        sec = builder.sitofp(builder.load(cgutils.gep_inbounds(builder, ts, 0, 0)), f64)
        nsec = builder.sitofp(builder.load(cgutils.gep_inbounds(builder, ts, 0, 1)), f64)
        return builder.fadd(sec, builder.fmul(nsec, ir.Constant(f64, 1e-9)))

    return types.float64(), codegen


monotonic = cast(Callable[[], float], _clock_gettime)
"""``monotonic()`` inside a ``@njit`` function: seconds of a monotonic clock (called from
Python, it raises: an intrinsic exists in compiled code only)."""
