"""Run ``qstore serve`` as a child process on a free loopback port (demo, bench, tests)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from app.sdk.client import wait_until_up


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextmanager
def running_server(
    database_url: str, port: int | None = None, env: dict[str, str] | None = None,
    quiet: bool = True, workers: int = 1,
) -> Iterator[str]:
    """Start a server on ``database_url`` (``workers`` processes); yields its base URL, stops
    it on exit."""
    port = port or free_port()
    cmd = [sys.executable, "-m", "app.cli", "serve", "--database-url", database_url,
           "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
           "--workers", str(workers)]
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(cmd, env={**os.environ, **(env or {})}, stdout=out, stderr=out)
    url = f"http://127.0.0.1:{port}"
    try:
        # a first start in a fresh checkout compiles every solver's numba kernels (cached
        # after): well under a minute on a quiet machine, longer on a loaded one. Those who
        # start a server here measure it or test it warm, as before the warm-up ran beside it
        wait_until_up(url, timeout=180.0, warm=True)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
