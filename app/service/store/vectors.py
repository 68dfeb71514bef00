"""A vector-reward model's k rewards of one edge as one value: k little-endian float64.

One ``rewards`` BLOB (``bytea``) per edge row keeps ``dst``, ``visits`` and the key stored
once for all k components (k scalar models repeat them k times; ``qstore bench vector``
measures both), and a whole model decodes with one ``numpy.frombuffer``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

DTYPE = np.dtype("<f8")


def pack(flat: Sequence[float] | NDArray[np.float64], k: int) -> list[bytes]:
    """``n × k`` rewards, row-major, as n values of ``8·k`` bytes each."""
    buf = np.asarray(flat, dtype=DTYPE).tobytes()
    width = DTYPE.itemsize * k
    return [buf[i:i + width] for i in range(0, len(buf), width)]


def unpack(blobs: Sequence[bytes], k: int) -> NDArray[np.float64]:
    """``[n, k]`` rewards of n stored values (each ``8·k`` bytes)."""
    joined = b"".join(blobs)
    if len(joined) != len(blobs) * DTYPE.itemsize * k:
        raise ValueError(f"stored reward vectors are not {k} float64 each")
    return np.frombuffer(joined, dtype=DTYPE).reshape(len(blobs), k).astype(np.float64)


def decode(blob: bytes) -> list[float]:
    """One stored value as its list of rewards."""
    values: list[float] = np.frombuffer(blob, dtype=DTYPE).tolist()
    return values
