"""Schemathesis hooks (``SCHEMATHESIS_HOOKS``): how to send the bodies that are not JSON."""

from __future__ import annotations

import json
from typing import Any

import schemathesis


def _as_bytes(value: Any) -> bytes:
    if isinstance(value, bytes):
        return value
    if isinstance(value, str):
        return value.encode("utf-8", "surrogatepass")
    return json.dumps(value).encode() + b"\n"


@schemathesis.serializer("application/x-ndjson")
def ndjson(ctx: Any, value: Any) -> bytes:
    """The edges body is declared a string; anything else goes as one JSON line."""
    return _as_bytes(value)


@schemathesis.serializer("application/x-npy", "application/x-npz")
def numpy_file(ctx: Any, value: Any) -> bytes:
    """A table file is declared binary; whatever is generated goes as its bytes."""
    return _as_bytes(value)
