"""uvicorn's own refusals as problems: a request that is not valid HTTP/1.1 (a request line
or header past the parser's limits, ``Content-Length`` beside ``Transfer-Encoding``, a bad
chunk size) never reaches the application, and uvicorn answers it with a ``text/plain`` 400.

These protocol classes answer the same 400 as an RFC 9457 problem instead; ``qstore serve``
passes :data:`PROTOCOL` to uvicorn as its ``http`` implementation (httptools where it is
installed, as uvicorn's ``auto`` would pick, else h11). The connection is closed after it,
as uvicorn does: where a request ends in a stream that does not parse is unknown.
"""

from __future__ import annotations

import asyncio
import json

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

PROBLEM = b"application/problem+json"


def problem_body(message: str) -> bytes:
    return json.dumps({
        "type": "about:blank", "title": "Bad request", "status": 400,
        "detail": f"the request is not valid HTTP/1.1 and was not read: {message}",
    }).encode()


class ProblemH11Protocol(H11Protocol):
    def send_400_response(self, msg: str) -> None:
        body = problem_body(msg)
        headers = [(b"content-type", PROBLEM), (b"content-length", str(len(body)).encode()),
                   (b"connection", b"close")]
        for event in (h11.Response(status_code=400, headers=headers, reason=b"Bad Request"),
                      h11.Data(data=body), h11.EndOfMessage()):
            self.transport.write(self.conn.send(event))
        self.transport.close()


PROTOCOL: type[asyncio.Protocol] = ProblemH11Protocol
try:
    from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol
except ImportError:  # pragma: no cover - uvicorn[standard] brings httptools
    pass
else:

    class ProblemHttpToolsProtocol(HttpToolsProtocol):
        def send_400_response(self, msg: str) -> None:
            body = problem_body(msg)
            head = [STATUS_LINE[400]]
            for name, value in self.server_state.default_headers:
                head.extend([name, b": ", value, b"\r\n"])
            head.append(b"content-type: " + PROBLEM + b"\r\ncontent-length: "
                        + str(len(body)).encode() + b"\r\nconnection: close\r\n\r\n")
            self.transport.write(b"".join(head) + body)
            self.transport.close()

    PROTOCOL = ProblemHttpToolsProtocol
