"""The OpenAPI document: examples of every error, the bearer scheme, problem+json throughout.

Routes name the problems they can answer with ``responses=problems(404, 409)``; the schema
then says ``application/problem+json`` with an example of each. :func:`install` finishes the
document once for all routes: FastAPI's own 422 becomes the problem it really is, every
guarded route documents its 401, every route with a body its 413, and the bearer scheme is
declared (optional: the server may run without tokens).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from app.contract.common import Problem
from app.contract.models import QTableJson
from app.service.api.guard import OPEN_PATHS, PROBLEM

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}


def _example(status: int, title: str, detail: str, **extra: Any) -> dict[str, Any]:
    return {"type": "about:blank", "title": title, "status": status, "detail": detail,
            "instance": "/models/7", **extra}


EXAMPLES: dict[int, tuple[str, dict[str, Any]]] = {
    400: ("The request could not be read", _example(
        400, "Client disconnected", "the request body ended early")),
    401: ("The bearer token is missing or wrong", _example(
        401, "Unauthorized", "a write needs Authorization: Bearer <token>")),
    404: ("No such resource", _example(404, "Not found", "no model with id 7", model=7)),
    408: ("The body stalled, or did not arrive whole in time", _example(
        408, "Request timeout", "no part of the body arrived for 60 s (ingest_idle_timeout): "
        "nothing was stored", limit="ingest_idle_timeout")),
    409: ("The resource's state forbids it", _example(
        409, "Conflict", "model 7 is sealed (ready): it accepts no more edges", model=7)),
    413: ("The body is over a cap", _example(
        413, "Content too large", "the request body is larger than this server's limit of "
        "16777216 bytes (max_json_bytes)", limit="max_json_bytes")),
    415: ("The body's media type is not accepted", _example(
        415, "Unsupported media type",
        "send edges as application/x-ndjson, one edge a line; got 'text/plain'")),
    422: ("The request is invalid, or over a cap", _example(
        422, "Unprocessable content", "line 3: dst 12 is out of the env's range 0..9",
        line=3, field="dst")),
    503: ("The store is busy; retry", _example(
        503, "Service unavailable", "the store is busy with other writes; retry shortly")),
}


def problem_content(status: int) -> dict[str, Any]:
    return {PROBLEM: {"schema": PROBLEM_REF, "example": EXAMPLES[status][1]}}


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` of a route that can answer with these problems."""
    return {s: {"description": EXAMPLES[s][0], "content": problem_content(s)} for s in statuses}


def example_content(example: Any, media: str = "application/json") -> dict[str, Any]:
    return {"content": {media: {"example": example}}}


def install(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        doc = get_openapi(title=app.title, version=app.version, summary=app.summary,
                          description=app.description, routes=app.routes)
        components = doc.setdefault("components", {})
        schemas = components.setdefault("schemas", {})
        for model in (Problem, QTableJson):  # documented, though no route parses them
            schemas[model.__name__] = model.model_json_schema(
                ref_template="#/components/schemas/{model}")
        for name in ("HTTPValidationError", "ValidationError"):
            schemas.pop(name, None)
        components["securitySchemes"] = {"bearer": {
            "type": "http", "scheme": "bearer",
            "description": "QSTORE_API_TOKEN for writes; QSTORE_READ_TOKEN (or the API "
                           "token) for reads when it is set. Not needed when neither is set.",
        }}
        for path, item in doc.get("paths", {}).items():
            for op in item.values():
                responses = op.setdefault("responses", {})
                if "422" in responses:
                    responses["422"] = {"description": EXAMPLES[422][0],
                                        "content": problem_content(422)}
                if path not in OPEN_PATHS:
                    op["security"] = [{"bearer": []}, {}]
                    responses.setdefault("401", {"description": EXAMPLES[401][0],
                                                 "content": problem_content(401)})
                if path != "/health":  # every other route takes a pooled connection
                    responses.setdefault("503", {"description": EXAMPLES[503][0],
                                                 "content": problem_content(503)})
                if "requestBody" in op:
                    for status in (400, 408, 413):  # unreadable, stalled or too large
                        responses.setdefault(str(status), {"description": EXAMPLES[status][0],
                                                           "content": problem_content(status)})
        app.openapi_schema = doc
        return doc

    app.openapi = openapi  # type: ignore[method-assign]
