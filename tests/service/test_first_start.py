"""The first ``qstore serve`` after an install, on a fresh numba cache: ``/health`` answers
while the kernels still compile in the background (``/ready`` says ``warming``, the log says
so), a compose that comes first answers what it would after the warm-up, and ``/ready`` turns
``ok`` once the kernels are compiled."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from app.sdk.server_process import free_port
from tests.service.api.store_helpers import grid, sealed_true_model

WARM_UP_LIMIT = 600.0
"""Seconds the whole warm-up may take on a loaded machine (about 50 on a quiet one)."""


def _first_answer(url: str, proc: subprocess.Popen[bytes], timeout: float) -> httpx.Response:
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, "the server exited"
        try:
            return httpx.get(url, timeout=2.0)
        except httpx.TransportError:
            assert time.monotonic() < deadline, f"no answer from {url} in {timeout} s"
            time.sleep(0.05)


@pytest.mark.slow  # every kernel compiled from nothing: a minute of CPU, more on a busy machine
def test_health_answers_while_the_kernels_compile_and_a_first_compose_is_right(
        tmp_path: Path) -> None:
    # SQLite only: what is measured is the server's start, not its database
    database_url = f"sqlite:///{tmp_path / 'qstore.db'}"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = tmp_path / "serve.log"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    with log.open("wb") as out:
        began = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--database-url", database_url,
             "--host", "127.0.0.1", "--port", str(port), "--log-level", "info"],
            env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            health = _first_answer(f"{base}/health", proc, 120.0)
            up_after = time.monotonic() - began
            assert health.status_code == 200
            # nothing is compiled yet: the app started without waiting for the compiler
            assert httpx.get(f"{base}/ready").json()["status"] == "warming"
            print(f"/health answered {up_after:.1f} s after qstore serve started")
            with httpx.Client(base_url=base, timeout=WARM_UP_LIMIT) as http:
                mdp = grid(http, 5)
                models = [sealed_true_model(http, mdp, task) for task in ("path", "gold")]
                first = http.post("/compose", json={
                    "env": mdp.name, "terms": [{"model": m, "weight": 1.0} for m in models]})
                assert first.status_code == 200, first.text
                # the paper's combined optimum from (0,0) with right/down moves: 3W + 195
                assert first.json()["return"] == 3 * 5 + 195
                deadline = time.monotonic() + WARM_UP_LIMIT
                while http.get("/ready").json()["status"] == "warming":
                    assert time.monotonic() < deadline, "the warm-up never ended"
                    time.sleep(0.5)
                again = http.post("/compose", json={
                    "env": mdp.name, "terms": [{"model": m, "weight": 1.0} for m in models]})
                assert again.json()["path"] == first.json()["path"]
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    text = log.read_text()
    assert "compiling the kernels in the background" in text
    assert "kernels ready after" in text
    assert text.index("compiling the kernels") < text.index("Application startup complete")
