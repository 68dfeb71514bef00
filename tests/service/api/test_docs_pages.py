"""``/docs`` and ``/redoc`` work where the service runs: their scripts come from the service,
and in headless Chromium with no name but loopback resolvable they list every operation."""

from __future__ import annotations

import re
from typing import Any

import httpx
import pytest

from tests.browser import rendered_dom

PAGES = ("/docs", "/redoc")


@pytest.fixture(scope="module")
def operations(server) -> list[tuple[str, str]]:
    """``(tag, operationId)`` of every operation the schema lists."""
    doc: dict[str, Any] = httpx.get(f"{server.base_url}/openapi.json").json()
    found = [(op["tags"][0], op["operationId"])
             for item in doc["paths"].values() for op in item.values()]
    assert len(found) >= 19
    return found


@pytest.mark.parametrize("page", PAGES)
def test_the_pages_load_nothing_from_another_host(server, page):
    html = httpx.get(server.base_url + page).text
    assets = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert assets, html
    for url in assets:
        assert url.startswith("/docs/assets/"), url
        response = httpx.get(server.base_url + url)
        assert response.status_code == 200, url
        assert len(response.content) > 1000, url
    assert "https://" not in html and "http://" not in html


def test_swagger_ui_lists_every_operation(server, operations):
    dom = rendered_dom(f"{server.base_url}/docs")
    missing = [op for tag, op in operations if f'id="operations-{tag}-{op}"' not in dom]
    assert not missing, f"Swagger UI did not render {missing}"
    assert 'data-path="/compose"' in dom


def test_redoc_lists_every_operation(server, operations):
    dom = rendered_dom(f"{server.base_url}/redoc")
    missing = [op for tag, op in operations if f'id="tag/{tag}/operation/{op}"' not in dom]
    assert not missing, f"ReDoc did not render {missing}"
