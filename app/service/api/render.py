"""Large answers serialized in the route's worker thread, not on the event loop."""

from __future__ import annotations

from fastapi import Response
from pydantic import BaseModel


def json_bytes(page: BaseModel) -> Response:
    """``page`` as JSON, serialized by the caller's thread.

    Returned as a model, a sync route's answer is validated and encoded by FastAPI and
    dumped by ``JSONResponse`` on the event loop: for a 10 000-edge page that is tens of
    milliseconds of the loop's time per request, and 64 such readers stalled ``/health`` for
    seconds (issue 18). Routes keep ``response_model=`` so OpenAPI documents the same
    schema; by alias, as FastAPI dumps it, so the document is the same (inf/NaN as ``null``)."""
    return Response(page.model_dump_json(by_alias=True), media_type="application/json")
