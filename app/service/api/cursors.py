"""Opaque pagination cursors: the last key a page returned, as URL-safe base64 JSON."""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any

from app.contract.common import MAX_INT64
from app.service.errors import Invalid


def encode(kind: str, key: list[int]) -> str:
    raw = json.dumps({kind: key}, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode()


def decode(cursor: str, kind: str, size: int) -> list[int]:
    """The key of a cursor :func:`encode` made for ``kind``; a 422 naming ``cursor`` for
    anything else (another listing's cursor, or text that never was one)."""
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        doc: Any = json.loads(base64.urlsafe_b64decode(padded.encode("ascii")))
    except (ValueError, UnicodeError, binascii.Error):
        doc = None
    key = doc.get(kind) if isinstance(doc, dict) and len(doc) == 1 else None
    if (not isinstance(key, list) or len(key) != size
            or not all(type(k) is int and -1 <= k <= MAX_INT64 for k in key)):
        raise Invalid("cursor is not one this listing returned: pass next_cursor as it came",
                      field="cursor")
    return key
