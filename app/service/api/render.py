"""Large answers serialized in the route's worker thread, not on the event loop."""

from __future__ import annotations

from collections.abc import Sequence

import orjson
from fastapi import Response
from pydantic import BaseModel

from app.service.store.edges import EdgeRow


def json_bytes(page: BaseModel) -> Response:
    """``page`` as JSON, serialized by the caller's thread.

    Returned as a model, a sync route's answer is validated and encoded by FastAPI and
    dumped by ``JSONResponse`` on the event loop: for a 10 000-edge page that is tens of
    milliseconds of the loop's time per request, and 64 such readers stalled ``/health`` for
    seconds (issue 18). Routes keep ``response_model=`` so OpenAPI documents the same
    schema; by alias, as FastAPI dumps it, so the document is the same (inf/NaN as ``null``)."""
    return Response(page.model_dump_json(by_alias=True), media_type="application/json")


def edge_page(model_id: int, rows: Sequence[EdgeRow], next_cursor: str | None) -> Response:
    """An :class:`~app.contract.models.EdgePage` of the driver's rows, by orjson, without a
    model object per edge: the same document as :func:`json_bytes` of the page (orjson, like
    pydantic, writes floats shortest-round-trip and inf/NaN as ``null``), in a fraction of the
    GIL's time, which is what the event loop, and so ``/health``, waits for while many large
    pages are read at once (issue 18)."""
    items = [{"src": s, "action": a, "dst": d, "q": q, "reward": r, "visits": v}
             for s, a, d, q, r, v in rows]
    return Response(orjson.dumps({"model": model_id, "items": items, "next_cursor": next_cursor}),
                    media_type="application/json")
