"""The REST contract: the typed bodies the service and its clients share, one module per domain.

It imports pydantic and nothing of the engine (no numba, no solver), so a client that talks
HTTP loads only this (a test holds it to that)."""
