"""A live ``qstore serve`` per test module, and the peak memory of its process: for the tests
that measure what a request costs the server itself (not an in-process app)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.helpers import ServerProcess

MB = 2**20


def live_server_fixtures(name: str, timeout: float = 60, env: dict[str, str] | None = None
                         ) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """``server`` (module-scoped, on a fresh database of each kind) and ``http`` (a client of
    it) fixtures; a module binds them as ``server, http = live_server_fixtures(…)``."""

    @pytest.fixture(scope="module")
    def server(databases) -> Iterator[ServerProcess]:
        with ServerProcess(databases.new(name), env=env) as srv:
            yield srv

    @pytest.fixture
    def http(server) -> Iterator[httpx.Client]:
        with httpx.Client(base_url=server.base_url, timeout=timeout) as client:
            yield client

    return server, http


def _status(pid: int, key: str) -> int:
    for row in Path(f"/proc/{pid}/status").read_text().splitlines():
        if row.startswith(key + ":"):
            return int(row.split()[1]) * 1024
    raise KeyError(key)


class PeakMemory:
    """The growth of a process's peak resident set over a block (its high-water mark is
    reset first, so a transient allocation counts as much as a lasting one)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.growth = 0

    def __enter__(self) -> PeakMemory:
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")  # resets VmHWM to VmRSS
        self.before = _status(self.pid, "VmRSS")
        return self

    def __exit__(self, *exc: object) -> None:
        self.growth = _status(self.pid, "VmHWM") - self.before


def peak(server: ServerProcess) -> PeakMemory:
    assert server.proc is not None
    return PeakMemory(server.proc.pid)
