"""Headless Chromium (Debian's ``chromium``) for the tests that look at a page as a browser does.

Chromium runs with every host name but loopback unresolvable, so a page that needs a CDN shows
what it would show on a machine without internet. A local run without chromium skips those
tests and says why; under CI (``CI=true``) they fail instead: CI installs it (``.ci/run``).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.databases import in_ci

NAMES = ("chromium", "chromium-browser")
OFFLINE = "MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost"
"""``--host-resolver-rules``: nothing but this machine resolves, as without internet."""


def chromium_binary() -> str:
    """The chromium to run; skips the test without one (fails under CI)."""
    found = next((path for name in NAMES if (path := shutil.which(name))), None)
    if found is None:
        reason = ("headless chromium is not installed (apt-get install chromium): "
                  "skipped the browser tests")
        if in_ci():
            pytest.fail(f"CI needs chromium: {reason}")
        pytest.skip(reason)
    return found


def _run(args: list[str], timeout: float) -> str:
    binary = chromium_binary()
    with tempfile.TemporaryDirectory() as profile:
        done = subprocess.run(
            [binary, "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--no-first-run", f"--user-data-dir={profile}", f"--host-resolver-rules={OFFLINE}",
             "--virtual-time-budget=10000", *args],
            capture_output=True, text=True, timeout=timeout, check=False,
        )
    if done.returncode != 0:
        raise AssertionError(f"chromium exited {done.returncode}: {done.stderr[-2000:]}")
    return done.stdout


def rendered_dom(url: str, timeout: float = 120.0) -> str:
    """The page's DOM after its scripts ran (``--dump-dom``)."""
    return _run(["--dump-dom", url], timeout)


def screenshot(url: str, path: Path, size: str = "1280,1600", timeout: float = 120.0) -> Path:
    """A PNG of the rendered page."""
    _run([f"--screenshot={path}", f"--window-size={size}", "--hide-scrollbars", url], timeout)
    return path
