"""RFC 9457 problem details for every error the service returns."""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect

from app.service.api.guard import BodyTimeout, BodyTooLarge
from app.service.errors import QstoreError

log = logging.getLogger("qstore")
MEDIA_TYPE = "application/problem+json"


def problem(request: Request, status: int, title: str, detail: str, **extra: Any) -> JSONResponse:
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail,
            "instance": request.url.path, **extra}
    return JSONResponse(body, status_code=status, media_type=MEDIA_TYPE)


def _location(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path")]
    return ".".join(parts) or "body"


def _field_error(error: Any) -> dict[str, str]:
    loc = tuple(error.get("loc", ()))
    if error.get("type") == "json_invalid":  # its loc is the offset, not a field
        reason = (error.get("ctx") or {}).get("error", "")
        return {"field": "body", "message": f"not valid JSON at character {loc[-1]}: {reason}"}
    return {"field": _location(loc), "message": error.get("msg", "")}


def allowed_methods(request: Request) -> str | None:
    """Every method the API takes at this path, from its OpenAPI document (FastAPI makes a
    route per method, and Starlette's own ``Allow`` names only the first route's)."""
    table: list[tuple[re.Pattern[str], set[str]]] | None = getattr(
        request.app.state, "allow_table", None)
    if table is None:
        table = []
        for path, item in request.app.openapi().get("paths", {}).items():
            segments = ("[^/]+" if s.startswith("{") else re.escape(s) for s in path.split("/"))
            methods = {m.upper() for m in item}
            table.append((re.compile("^" + "/".join(segments) + "/?$"),
                          methods | ({"HEAD"} if "GET" in methods else set())))
        request.app.state.allow_table = table
    found = set().union(*(m for regex, m in table if regex.match(request.url.path)))
    return ", ".join(sorted(found)) if found else None


_RETRYABLE_SQLSTATES = frozenset({"40001", "40P01", "57P01", "57P03", "53300", "08006", "08003",
                                  "08000"})
"""PostgreSQL's serialization failure, deadlock, admin shutdown, not yet accepting
connections, too many connections, and lost connections."""


_RETRYABLE_MESSAGES = ("database is locked", "too many clients", "too many connections",
                       "connection slots are reserved", "the database system is starting up",
                       "the database system is shutting down")
"""SQLite's busy timeout, and PostgreSQL refusing a new connection (no slot left: SQLSTATE
53300, or starting or stopping: 57P03), which psycopg reports without a SQLSTATE."""


def _transient(exc: OperationalError) -> bool:
    """An error after which nothing was written and the same request may be sent again."""
    message = str(exc.orig)
    if exc.connection_invalidated or any(m in message for m in _RETRYABLE_MESSAGES):
        return True
    return getattr(exc.orig, "sqlstate", None) in _RETRYABLE_SQLSTATES


def install(app: FastAPI) -> None:
    @app.exception_handler(QstoreError)
    async def _domain(request: Request, exc: QstoreError) -> JSONResponse:
        response = problem(request, exc.status, exc.title, exc.detail, **exc.extra)
        response.headers.update(exc.headers)
        return response

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [_field_error(e) for e in exc.errors()]
        first = errors[0] if errors else {"field": "body", "message": "invalid request"}
        return problem(request, 422, "Unprocessable content",
                       f"{first['field']}: {first['message']}", errors=errors)

    @app.exception_handler(BodyTooLarge)
    async def _too_large(request: Request, exc: BodyTooLarge) -> JSONResponse:
        return problem(request, 413, "Content too large", str(exc.detail), limit=exc.limit)

    @app.exception_handler(BodyTimeout)
    async def _timeout(request: Request, exc: BodyTimeout) -> JSONResponse:
        response = problem(request, 408, "Request timeout", str(exc.detail), limit=exc.limit)
        response.headers["Connection"] = "close"
        return response

    @app.exception_handler(PoolTimeout)
    async def _pool(request: Request, exc: PoolTimeout) -> JSONResponse:
        # Every pooled connection is in use past db_pool_timeout: nothing was done, and the
        # same request can be sent again once the load passes.
        log.warning("no free database connection for %s: %s", request.url.path, exc)
        response = problem(request, 503, "Service unavailable",
                           "every database connection is in use; retry shortly",
                           limit="db_pool_timeout")
        response.headers["Retry-After"] = "1"
        return response

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        response = problem(request, exc.status_code, str(exc.detail), str(exc.detail))
        response.headers.update(exc.headers or {})
        allow = allowed_methods(request) if exc.status_code == 405 else None
        if allow is not None:
            response.headers["Allow"] = allow
        return response

    @app.exception_handler(ClientDisconnect)
    async def _gone(request: Request, exc: ClientDisconnect) -> JSONResponse:
        log.info("client went away during %s: nothing stored", request.url.path)
        return problem(request, 400, "Client disconnected", "the request body ended early")

    @app.exception_handler(DataError)
    async def _data(request: Request, exc: DataError) -> JSONResponse:
        # A value the database refuses to take or compare: PostgreSQL text with a NUL
        # character, a number out of a column's range. Nothing was written.
        log.info("database refused a value on %s: %s", request.url.path, exc.orig)
        return problem(request, 422, "Unprocessable content",
                       "a value in the request cannot be used by the database (text with a "
                       "NUL character, or a number out of range)")

    @app.exception_handler(OperationalError)
    async def _database(request: Request, exc: OperationalError) -> JSONResponse:
        if _transient(exc):
            # SQLite's busy timeout ran out behind another writer, PostgreSQL chose this
            # transaction as a deadlock victim, lost its connection or had no slot for a new
            # one: nothing was written, and the same request can simply be sent again.
            response = problem(request, 503, "Service unavailable",
                               "the store is busy or briefly unreachable; retry shortly")
            response.headers["Retry-After"] = "1"
            return response
        log.exception("database error on %s", request.url.path)
        return problem(request, 500, "Internal server error", "a database error occurred")

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s", request.url.path)
        return problem(request, 500, "Internal server error", "an unexpected error occurred")
