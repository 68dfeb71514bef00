"""The console's pages at ``/ui``: one HTML shell for every page, its script and style from the
package (no CDN, no build step). The pages hold no data: their script fetches it from the API
with the browser's token, so the pages themselves are open like ``/docs``."""

from __future__ import annotations

import html
from functools import cache
from importlib.resources import files

from fastapi import APIRouter, FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from app.service.api.guard import UI_PATH

STATIC = files("app.ui") / "static"

router = APIRouter(prefix=UI_PATH, include_in_schema=False)


@cache
def _shell() -> str:
    return (STATIC / "page.html").read_text(encoding="utf-8")


def _page(page: str, title: str) -> HTMLResponse:
    # the title holds the env's name from the URL: escaped, it cannot open a tag
    text = _shell().replace("__PAGE__", page).replace("__TITLE__", html.escape(title))
    return HTMLResponse(text, headers={"Cache-Control": "no-cache"})


@router.get("")
def envs_page() -> HTMLResponse:
    return _page("envs", "envs")


@router.get("/envs/{name}")
def env_page(name: str) -> HTMLResponse:
    return _page("env", name)


@router.get("/envs/{name}/compose")
def compose_page(name: str) -> HTMLResponse:
    return _page("compose", f"{name}: compose")


@router.get("/envs/{name}/front")
def front_page(name: str) -> HTMLResponse:
    return _page("front", f"{name}: front")


def install(app: FastAPI) -> None:
    """Serve the script and the style beside the pages."""
    app.mount(f"{UI_PATH}/static", StaticFiles(directory=str(STATIC)), name="ui-static")
