"""A headless Chromium driven by Playwright (its Python package; Debian's ``chromium``, no
browser download), offline as in :mod:`tests.browser`. Without playwright or chromium a local
run skips these tests and says why; under CI (``CI=true``) they fail instead."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.browser import OFFLINE, chromium_binary
from tests.databases import in_ci


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = ("playwright is not installed (pip install -e \".[dev]\"): skipped the console "
                  "tests")
        if in_ci():
            pytest.fail(f"CI needs playwright: {reason}")
        pytest.skip(reason)
    with sync_playwright() as p:
        chromium = p.chromium.launch(
            executable_path=chromium_binary(), headless=True,
            args=["--no-sandbox", "--disable-gpu", f"--host-resolver-rules={OFFLINE}"])
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A fresh page (its own storage: no token left from another test) that fails the test
    on a script error."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    yield page
    context.close()
    assert not errors, f"the page's script failed: {errors}"
