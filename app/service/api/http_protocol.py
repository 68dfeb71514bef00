"""The HTTP/1.1 connection, bounded: what uvicorn leaves open is closed or refused here, before
anything reaches the application.

``qstore serve`` passes :class:`BoundedHttpToolsProtocol` to uvicorn as its ``http``
implementation. On top of uvicorn's httptools protocol it

- closes a connection whose request head (request line and headers) has not arrived whole
  within ``QSTORE_HEADER_TIMEOUT`` seconds of the connection opening, or of the head's first
  byte on a kept-alive connection (uvicorn times only the idle wait between requests), with a
  408 problem;
- refuses a header line longer than ``QSTORE_MAX_HEADER_LINE_BYTES`` (431; a request line:
  414) and a head larger than ``QSTORE_MAX_HEADER_BYTES`` (431), counting bytes as they
  arrive, so that a header that never ends holds no more than the limit (httptools would
  gather it whole);
- keeps the open connections at ``QSTORE_MAX_CONNECTIONS`` (by default below the process's
  file descriptors): past it, a new connection closes the longest-open ones that have no
  request in flight (half-sent heads, idle keep-alives); when every one has a request in
  flight, the newcomer's requests are answered 503 with ``Retry-After`` — except ``/health``
  and ``/ready``, which are always answered;
- drops a connection whose client reads none of its response for ``QSTORE_WRITE_TIMEOUT``
  seconds, and with it the response's buffered bytes (asyncio would hold them as long as the
  socket stays open);
- answers every refusal, its own and the parser's (a request that is not valid HTTP/1.1),
  as an RFC 9457 problem, never uvicorn's ``text/plain``. The connection is closed after it:
  where the next request would begin in a stream that does not parse is unknown.
"""

from __future__ import annotations

import heapq
import json
import logging
import resource
import time
from asyncio import TimerHandle
from dataclasses import dataclass
from functools import cache
from typing import Any

import httptools
from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol

from app.service.config import Settings, get_settings

PROBLEM = b"application/problem+json"
ALWAYS_ANSWERED = frozenset({b"/health", b"/ready"})
"""Paths answered past the connection limit: the probes must see a loaded server as alive."""
FD_RESERVE = 256
"""File descriptors kept back from connections by default: database connections, spooled
bodies, log files, the kernel cache."""
LINGER_S = 2.0
"""Seconds a refused connection's further input is read and dropped before it is closed."""
log = logging.getLogger("qstore")


@dataclass(frozen=True)
class Limits:
    header_timeout: float
    max_header_bytes: int
    max_header_line: int
    max_connections: int
    write_timeout: float

    @classmethod
    def of(cls, settings: Settings) -> Limits:
        return cls(settings.header_timeout, settings.max_header_bytes,
                   settings.max_header_line_bytes,
                   settings.max_connections or default_max_connections(),
                   settings.write_timeout)


def default_max_connections() -> int:
    """The soft limit on open files less :data:`FD_RESERVE` (half of it on a small limit)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        soft = 1 << 20
    return max(soft - FD_RESERVE, soft // 2, 1)


@cache
def process_limits() -> Limits:
    return Limits.of(get_settings())


@dataclass(frozen=True)
class Refusal:
    status: int
    title: str
    detail: str
    limit: str | None = None
    retry_after: bool = False

    def body(self) -> bytes:
        problem: dict[str, Any] = {"type": "about:blank", "title": self.title,
                                   "status": self.status, "detail": self.detail}
        if self.limit is not None:
            problem["limit"] = self.limit
        return json.dumps(problem).encode()

    def headers(self, body: bytes) -> list[tuple[bytes, bytes]]:
        retry = [(b"retry-after", b"1")] if self.retry_after else []
        return [(b"content-type", PROBLEM), (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"), *retry]

    def raw(self, default_headers: list[tuple[bytes, bytes]]) -> bytes:
        body = self.body()
        head = [STATUS_LINE[self.status]]
        for name, value in [*default_headers, *self.headers(body)]:
            head.extend([name, b": ", value, b"\r\n"])
        return b"".join([*head, b"\r\n", body])


class _Refused(Exception):
    """Raised from a parser callback to stop the parse; the refusal is kept on the protocol."""


def invalid_http(message: str) -> Refusal:
    return Refusal(400, "Bad request",
                   f"the request is not valid HTTP/1.1 and was not read: {message}")


def _too_long(what: str, cap: int, limit: str, status: int = 431) -> Refusal:
    title = "URI too long" if status == 414 else "Request header fields too large"
    return Refusal(status, title, f"{what} is longer than this server's limit of {cap} bytes "
                   f"({limit}): the request was not read", limit)


class BoundedHttpToolsProtocol(HttpToolsProtocol):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.limits = process_limits()
        self.opened = time.monotonic()
        self.head_bytes: int | None = 0
        """Bytes of the request head being received; ``None`` while a body is."""
        self.refusal: Refusal | None = None
        """What a parser callback refused, for the answer to the parse error it raised."""
        self.refused = False
        self.past_limit = False
        self.header_timer: TimerHandle | None = None
        self.write_timer: TimerHandle | None = None

    # -- the connection ------------------------------------------------------------------------

    def connection_made(self, transport: Any) -> None:
        super().connection_made(transport)
        self._arm_header_timer()
        self._make_room()

    def connection_lost(self, exc: Exception | None) -> None:
        for timer in (self.header_timer, self.write_timer):
            if timer is not None:
                timer.cancel()
        super().connection_lost(exc)

    def in_flight(self) -> bool:
        return self.cycle is not None and not self.cycle.response_complete

    def _make_room(self) -> None:
        if len(self.connections) <= self.limits.max_connections:
            return
        # those closed before are still in the set until the loop has run their close
        live = [c for c in self.connections if not c.transport.is_closing()]
        over = len(live) - self.limits.max_connections
        if over <= 0:
            return
        idle = [c for c in live if c is not self
                and isinstance(c, BoundedHttpToolsProtocol) and not c.in_flight()]
        for victim in heapq.nsmallest(over, idle, key=lambda c: c.opened):
            victim.transport.close()
        if len(idle) < over:
            self.past_limit = True
            log.warning("%d connections open, every one with a request in flight, past the "
                        "limit of %d (max_connections): this one gets 503s but /health and "
                        "/ready", len(self.connections), self.limits.max_connections)

    # -- the request head ----------------------------------------------------------------------

    def _arm_header_timer(self) -> None:
        if self.header_timer is None:
            self.header_timer = self.loop.call_later(self.limits.header_timeout,
                                                     self._header_timed_out)

    def _header_timed_out(self) -> None:
        self.header_timer = None
        if self.transport.is_closing():
            return
        if self.in_flight():  # a pipelined head behind a running request: its clock restarts
            self._arm_header_timer()
            return
        timeout = self.limits.header_timeout
        self._refuse(Refusal(408, "Request timeout",
                             f"the request's headers did not arrive whole within {timeout:g} s "
                             "(header_timeout)", "header_timeout"))

    def data_received(self, data: bytes) -> None:
        if self.refused:
            return
        if self.head_bytes is None:
            super().data_received(data)
            return
        room = self.limits.max_header_bytes - self.head_bytes
        if len(data) <= room:
            self.head_bytes += len(data)
            super().data_received(data)
            return
        # Feed up to the cap: if the head ends within it, the rest is a body (or the next head)
        self.head_bytes += room
        super().data_received(data[:room])
        if self.refused:
            return
        if self.head_bytes is not None:
            cap = self.limits.max_header_bytes
            self._refuse(_too_long("the request's head (request line and headers)", cap,
                                   "max_header_bytes"))
            return
        self.data_received(data[room:])

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm_header_timer()

    def on_url(self, url: bytes) -> None:
        super().on_url(url)
        if len(self.url) > self.limits.max_header_line:
            self.refusal = _too_long("the request's target (its URL)",
                                     self.limits.max_header_line, "max_header_line_bytes", 414)
            raise _Refused

    def on_header(self, name: bytes, value: bytes) -> None:
        if len(name) + len(value) > self.limits.max_header_line:
            self.refusal = _too_long(f"the header {name[:64].decode('latin-1')!r}",
                                     self.limits.max_header_line, "max_header_line_bytes")
            raise _Refused
        super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self.head_bytes = None
        if self.header_timer is not None:
            self.header_timer.cancel()
            self.header_timer = None
        path = httptools.parse_url(self.url).path if self.past_limit else b""
        if not self.past_limit or path.rstrip(b"/") in ALWAYS_ANSWERED:
            super().on_headers_complete()
            return
        app = self.app
        self.app = unavailable  # uvicorn starts the request's task with self.app
        try:
            super().on_headers_complete()
        finally:
            self.app = app

    def on_message_complete(self) -> None:
        super().on_message_complete()
        self.head_bytes = 0

    # -- refusals ------------------------------------------------------------------------------

    def _unsupported_upgrade_warning(self) -> None:
        """Nothing to warn of: the service runs without WebSocket, and the Guard answers an
        upgrade request with a problem (uvicorn would log two lines a request)."""

    def send_400_response(self, msg: str) -> None:
        # uvicorn's answer to any parse error, a refusal raised from a callback among them
        self._refuse(self.refusal or invalid_http(msg))

    def _refuse(self, refusal: Refusal) -> None:
        """Answer ``refusal``, then read and drop what the client still sends for
        :data:`LINGER_S` before closing: a close with unread data would reset the connection,
        and the client lose the answer while it is still sending (a huge header)."""
        self.refused = True
        self.transport.write(refusal.raw(self.server_state.default_headers))
        if not self.transport.can_write_eof():
            self.transport.close()
            return
        self.transport.write_eof()
        self.flow.resume_reading()
        self.loop.call_later(LINGER_S, self.transport.close)

    # -- the response --------------------------------------------------------------------------

    def pause_writing(self) -> None:
        super().pause_writing()
        if self.write_timer is None:
            self._watch_writes(self.transport.get_write_buffer_size())

    def resume_writing(self) -> None:
        if self.write_timer is not None:
            self.write_timer.cancel()
            self.write_timer = None
        super().resume_writing()

    def _watch_writes(self, buffered: int) -> None:
        self.write_timer = self.loop.call_later(self.limits.write_timeout,
                                                self._check_writes, buffered)

    def _check_writes(self, before: int) -> None:
        """Drop the connection if the client read nothing of its response since the last
        check; ``abort`` discards the transport's buffer at once (``close`` would flush it)."""
        self.write_timer = None
        buffered = self.transport.get_write_buffer_size()
        if buffered < before:
            self._watch_writes(buffered)
            return
        log.warning("dropped a connection from %s: its client read none of %d buffered bytes "
                    "of its response for %g s (write_timeout)", self.client, buffered,
                    self.limits.write_timeout)
        self.transport.abort()


async def unavailable(scope: Any, receive: Any, send: Any) -> None:
    """The answer past the connection limit (an ASGI app, as uvicorn starts one)."""
    refusal = Refusal(503, "Service unavailable",
                      "the server has as many connections open as it may, each with a request "
                      "in flight (max_connections); retry shortly", "max_connections",
                      retry_after=True)
    body = refusal.body()
    await send({"type": "http.response.start", "status": 503, "headers": refusal.headers(body)})
    await send({"type": "http.response.body", "body": body})


PROTOCOL = BoundedHttpToolsProtocol
