"""In front of every route: bearer-token access and request-body caps (pure ASGI middleware).

Access (``QSTORE_API_TOKEN``, ``QSTORE_READ_TOKEN``):

- a write — ``POST``, ``PUT``, ``PATCH``, ``DELETE``, except ``POST /compose`` and
  ``POST /front``, which only read the store — needs ``Authorization: Bearer <API token>``
  when the API token is set (and the read token when only that is set: a write is never
  less guarded than a read);
- a read needs the read token or the API token when the read token is set, and is open
  otherwise;
- ``/health``, ``/ready``, the API's own docs (with their scripts) and the console's pages
  under ``/ui`` are always open (liveness probes; the pages hold no data, their script reads
  the API with the token the user gives it).

Tokens are compared in constant time (:func:`hmac.compare_digest`). A refusal is a 401
problem with ``WWW-Authenticate: Bearer``, sent before the body is read.

Body caps: a request whose ``Content-Length`` exceeds its route's cap is refused with a 413 at
once; a body without one (chunked) is counted as it arrives and refused as soon as it passes
the cap — the streamed ingest too, so nothing of it is stored. The problem's ``limit`` member
names the setting.

Body deadlines: every body must keep arriving (``QSTORE_INGEST_IDLE_TIMEOUT`` seconds at most
between two pieces) and be whole within ``QSTORE_BODY_TIMEOUT`` seconds of the request's
start; past either it is refused with a 408 (uvicorn itself never times a body out). No
request holds a database connection while its body arrives: JSON bodies are read before the
route's dependencies run, an ingest spools its body first (:mod:`app.service.api.spool`).
"""

from __future__ import annotations

import asyncio
import hmac
import re
import time

from fastapi.responses import JSONResponse
from pydantic import SecretStr
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.service.config import Settings

PROBLEM = "application/problem+json"
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
READ_ONLY_WRITES = frozenset({("POST", "/compose"), ("POST", "/front")})
"""Requests sent with a write method that change nothing: guarded as reads."""
OPEN_PATHS = frozenset({"/health", "/ready", "/openapi.json", "/docs", "/docs/oauth2-redirect",
                        "/redoc"})
DOCS_ASSETS = "/docs/assets"
"""Where the docs pages' scripts and styles are served (open like the pages)."""
UI_PATH = "/ui"
"""The console's pages and their static files (:mod:`app.ui`)."""
_INGEST = re.compile(r"^/models/[^/]+/edges/?$")
_QTABLE = re.compile(r"^/models/[^/]+/qtable/?$")


class BodyTooLarge(HTTPException):
    """The body passed its cap while it was being read (an ``HTTPException``, so that FastAPI
    passes it on from its own body parsing instead of turning it into a 400)."""

    def __init__(self, detail: str, limit: str) -> None:
        super().__init__(status_code=413, detail=detail)
        self.limit = limit


class BodyTimeout(HTTPException):
    """The body stalled, or did not arrive whole in time (an ``HTTPException`` for the same
    reason as :class:`BodyTooLarge`)."""

    def __init__(self, detail: str, limit: str) -> None:
        super().__init__(status_code=408, detail=detail)
        self.limit = limit


def problem_response(
    scope: Scope, status: int, title: str, detail: str,
    headers: dict[str, str] | None = None, **extra: object,
) -> JSONResponse:
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail,
            "instance": scope.get("path", ""), **extra}
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


def body_cap(settings: Settings, method: str, path: str) -> tuple[int, str]:
    """The cap on a request's body in bytes, and the setting that holds it."""
    if method == "POST" and _INGEST.match(path):
        return settings.max_body_bytes, "max_body_bytes"
    if method == "PUT" and _QTABLE.match(path):
        return settings.max_qtable_bytes, "max_qtable_bytes"
    return settings.max_json_bytes, "max_json_bytes"


def too_large_detail(cap: int, limit: str) -> str:
    return f"the request body is larger than this server's limit of {cap} bytes ({limit})"


def _matches(given: str, token: SecretStr | None) -> bool:
    return token is not None and hmac.compare_digest(
        given.encode(), token.get_secret_value().encode()
    )


def _bearer(scope: Scope) -> str | None:
    for name, value in scope.get("headers", ()):
        if name == b"authorization":
            scheme, _, credentials = value.decode("latin-1").strip().partition(" ")
            return credentials.strip() if scheme.lower() == "bearer" else ""
    return None


class Guard:
    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    def _refusal(self, scope: Scope) -> JSONResponse | None:
        """A 401 for a request without the token it needs, else ``None``."""
        method, path = scope["method"], scope["path"]
        api, read = self.settings.api_token, self.settings.read_token
        docs = (path in OPEN_PATHS or path.startswith(f"{DOCS_ASSETS}/") or path == UI_PATH
                or path.startswith(f"{UI_PATH}/"))
        if docs or (api is None and read is None):
            return None
        write = method in WRITE_METHODS and (method, path.rstrip("/")) not in READ_ONLY_WRITES
        accepted = [api or read] if write else ([read, api] if read is not None else [])
        if not accepted:
            return None
        given = _bearer(scope)
        if given and any(_matches(given, token) for token in accepted):
            return None
        what = "a write" if write else "a read"
        if given is None:
            detail, error = f"{what} needs Authorization: Bearer <token>", None
        else:
            detail, error = f"the bearer token is not valid for {what}", "invalid_token"
        challenge = 'Bearer realm="qstore"' + (f', error="{error}"' if error else "")
        return problem_response(scope, 401, "Unauthorized", detail,
                                headers={"WWW-Authenticate": challenge})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        refusal = self._refusal(scope) or _nul_refusal(scope) or _upgrade_refusal(scope)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        cap, limit = body_cap(self.settings, scope["method"], scope["path"])
        length = _content_length(scope)
        if length is not None and length > cap:
            response = problem_response(scope, 413, "Content too large",
                                        too_large_detail(cap, limit), limit=limit)
            await response(scope, receive, send)
            return
        seen, whole = 0, False
        idle, total = self.settings.ingest_idle_timeout, self.settings.body_timeout
        deadline = time.monotonic() + total

        async def counted() -> Message:
            nonlocal seen, whole
            if whole:  # the body is in: what follows is the wait for a disconnect
                return await receive()
            left = deadline - time.monotonic()
            try:
                async with asyncio.timeout(min(idle, left)):
                    message = await receive()
            except TimeoutError:
                if left <= idle:
                    raise BodyTimeout(f"the body did not arrive whole within {total:g} s "
                                      "(body_timeout): nothing was stored",
                                      "body_timeout") from None
                raise BodyTimeout(f"no part of the body arrived for {idle:g} s "
                                  "(ingest_idle_timeout): nothing was stored",
                                  "ingest_idle_timeout") from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > cap:
                    raise BodyTooLarge(too_large_detail(cap, limit), limit)
                whole = not message.get("more_body", False)
            return message

        await self.app(scope, counted, send)


def _nul_refusal(scope: Scope) -> JSONResponse | None:
    """A 422 for a path or query holding a NUL character, which no stored name has: SQLite
    would look it up and find nothing, PostgreSQL refuses such text; both answer this."""
    where = ("path" if "\x00" in scope["path"]
             else "query" if b"%00" in scope.get("query_string", b"") else None)
    if where is None:
        return None
    return problem_response(scope, 422, "Unprocessable content",
                            f"the {where} holds a NUL character (%00): no name or value has one",
                            field=where)


def _upgrade_refusal(scope: Scope) -> JSONResponse | None:
    """A 400 for a WebSocket upgrade: the service has no WebSocket endpoint (uvicorn runs
    without a WebSocket protocol, so the request arrives here as plain HTTP)."""
    for name, value in scope.get("headers", ()):
        if name == b"upgrade" and b"websocket" in value.lower():
            return problem_response(scope, 400, "Bad request",
                                    "this service has no WebSocket endpoint; send the request "
                                    "as plain HTTP, without Upgrade", field="upgrade",
                                    headers={"Connection": "close"})
    return None


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
