"""Errors the domain raises; the API turns each into an ``application/problem+json`` response.

Each carries the HTTP status it maps to, a short title, a detail for the person reading it,
and optional extension members (``line``, ``field``, ``limit``, …) that name what was wrong.
"""

from __future__ import annotations

from typing import Any


class QstoreError(Exception):
    status = 400
    title = "Bad request"
    headers: dict[str, str] = {}  # noqa: RUF012 - read only; set per instance when needed

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class NotFound(QstoreError):
    status = 404
    title = "Not found"


class Conflict(QstoreError):
    status = 409
    title = "Conflict"


class Invalid(QstoreError):
    status = 422
    title = "Unprocessable content"


class TooLarge(QstoreError):
    status = 413
    title = "Content too large"


class Unavailable(QstoreError):
    status = 503
    title = "Service unavailable"

