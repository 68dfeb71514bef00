"""An ingest body, received whole before the store is touched.

A database connection is a pooled, scarce thing; a client is not. Were the edges staged as
they arrived, a client trickling its body in would hold a pooled connection the whole time,
and a few dozen such clients would leave none for anyone else. The body is therefore spooled
first — in memory up to ``QSTORE_MAX_SPOOL_MEMORY`` bytes, then in a temporary file, never
past ``QSTORE_MAX_BODY_BYTES`` (the guard refuses it at that point) — within the guard's idle
and total deadlines, and only then parsed and staged on a connection, at the speed of the
disk.
"""

from __future__ import annotations

import tempfile
from collections.abc import AsyncIterator
from typing import IO

from app.service.errors import TooLarge

CHUNK_BYTES = 1 << 20
"""Bytes read from the spool at a time when it is parsed."""


def too_many_lines(max_lines: int) -> TooLarge:
    return TooLarge(f"the body has more than {max_lines} lines, this server's limit of edges a "
                    "request: split it (nothing was stored)", limit="max_edges_per_request")


async def spool(chunks: AsyncIterator[bytes], max_lines: int, in_memory: int) -> IO[bytes]:
    """The whole body, rewound, in a temporary file that the caller closes; refused (413,
    nothing stored) as soon as it has more than ``max_lines`` lines."""
    body = tempfile.SpooledTemporaryFile(max_size=in_memory)  # noqa: SIM115 - the caller's
    try:
        lines, open_line = 0, False
        async for chunk in chunks:
            if not chunk:
                continue
            lines += chunk.count(b"\n")
            open_line = not chunk.endswith(b"\n")
            if lines + open_line > max_lines:
                raise too_many_lines(max_lines)
            # page-cache writes: microseconds a chunk, not worth a thread hop each
            body.write(chunk)
        body.seek(0)
    except BaseException:
        body.close()
        raise
    return body
