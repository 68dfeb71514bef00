"""The console in a real browser, from a live server: each page shows what the API answers.

A Grid World with two models (every transition recorded with its true reward) is clicked
through env → model → compose → front; Deep Sea Treasure (concave) recorded by 5 000 random
episodes shows its 10 Pareto points and the published front's hypervolume; a server with a
read token gets it from the page's form.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pytest

from app.cli import main as cli
from app.sdk.client import Client
from tests.service.api.store_helpers import grid, sealed_true_model, server_with

SCREENSHOTS = os.environ.get("QSTORE_UI_SCREENSHOTS")
"""A directory to save a PNG of each page in (to look at them; unset: none saved)."""


def shown(x: float) -> str:
    """A number as the console writes it (the CLI's ``%.6g``)."""
    return f"{x:.6g}"


def load(page: Any, url: str) -> None:
    page.goto(url)
    page.wait_for_selector("body[data-ready=true]", timeout=60_000)


def snap(page: Any, name: str) -> None:
    if SCREENSHOTS:
        page.screenshot(path=str(Path(SCREENSHOTS) / f"{name}.png"), full_page=True)


def rows(page: Any, selector: str) -> list[list[str]]:
    return [[c.strip() for c in tr.locator("td").all_inner_texts()]
            for tr in page.locator(f"{selector} tbody tr").all()]


@pytest.fixture(scope="module")
def grid_env(server) -> dict[str, Any]:
    with Client(server.base_url) as client:
        mdp = grid(client.http, 5)
        models = [sealed_true_model(client.http, mdp, task) for task in ("path", "gold")]
        return {"env": client.get_env(mdp.name), "models": models}


@pytest.fixture(scope="module")
def dst(server) -> str:
    pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
    from tests.helpers import unique_name

    name = unique_name("dst")
    with Client(server.base_url) as client:
        client.request("POST", "/envs", json={
            "name": name, "kind": "mo-gymnasium",
            "params": {"id": "deep-sea-treasure-concave-v0"}})
    cli(["record", "--server", server.base_url, "--env", name, "--episodes", "5000",
         "--seed", "0", "--policy", "random", "--no-progress", "--json"])
    return name


def test_click_through_env_model_compose_front(server, grid_env, page) -> None:
    env, (path_model, gold_model) = grid_env["env"], grid_env["models"]
    name = env["name"]
    with Client(server.base_url) as client:
        envs = client.request("GET", "/envs")
        models = list(client.iter_models(env=name))
        counts: dict[str, int] = {}
        for m in client.iter_models():
            counts[m["env"]] = counts.get(m["env"], 0) + 1

    load(page, f"{server.base_url}/ui")
    snap(page, "envs")
    listed = {r[0]: r for r in rows(page, "#env-table")}
    assert set(listed) == {e["name"] for e in envs}
    assert listed[name] == [name, "grid", "25", "2", "deterministic",
                            ", ".join(env["reward_names"]), str(counts[name])]

    page.click(f"#env-table a[href='/ui/envs/{quote(name)}']")
    page.wait_for_selector("#model-table")
    snap(page, "env")
    assert page.locator("h1").inner_text() == name
    assert rows(page, "#model-table") == [
        [str(m["id"]), m["task"], str(m["version"]), m["status"], ", ".join(m["aliases"]),
         str(m["n_edges"]), "one reward", "compose"] for m in models]
    assert page.locator("#grid-picture rect").count() == 25  # the 5×5 grid

    page.click(f"#model-table tr[data-model='{gold_model}'] a.compose-model")
    page.wait_for_selector("#compose-button")
    # the env's page linked this model: it is the one term chosen
    assert page.locator("#terms input.use:checked").count() == 1
    page.locator("#terms tr").filter(has_text="path v1").locator("input.use").check()
    page.locator("#terms tr").filter(has_text="gold v1").locator("input.weight").fill("2")
    page.click("#compose-button")
    page.wait_for_selector("#path-table")
    snap(page, "compose")
    with Client(server.base_url) as client:
        answer = client.compose({"env": name, "terms": [
            {"model": path_model, "weight": 1.0}, {"model": gold_model, "weight": 2.0}]})
    assert page.locator("#return").inner_text() == shown(answer["return"])
    assert page.locator("#reached").inner_text() == "yes"
    assert page.locator("#guarantee").inner_text() == answer["guarantee"]
    assert rows(page, "#path-table") == [
        [str(t), str(s["state"]), s["action_name"], str(s["next_state"]), shown(s["reward"])]
        for t, s in enumerate(answer["path"])]
    assert page.locator("#grid-path").count() == 1

    page.click("#front-link")
    page.wait_for_selector("#points-table")
    snap(page, "front-grid")
    # by default: the newest ready model's two first components, or (one reward each) the
    # two newest models
    with Client(server.base_url) as client:
        front = client.front({"env": name, "kind": "pareto", "terms": [
            {"model": path_model}, {"model": gold_model}]})
    count = len(front["points"])
    assert page.locator("#point-count").inner_text() == f"{count} points"
    assert rows(page, "#points-table") == [
        [str(i), *map(shown, p["returns"]), str(len(p["path"]))]
        for i, p in enumerate(front["points"])]


def test_deep_sea_treasures_front_shows_its_ten_points_and_the_published_hypervolume(
        server, dst, page) -> None:
    mo_gymnasium = pytest.importorskip("mo_gymnasium")
    pytest.importorskip("pymoo", reason="the extra 'fronts' is not installed")
    from pymoo.indicators.hv import HV

    load(page, f"{server.base_url}/ui/envs/{quote(dst)}/front")
    snap(page, "front")
    with Client(server.base_url) as client:
        (model,) = client.iter_models(env=dst)
        front = client.front({"env": dst, "kind": "pareto", "terms": [
            {"model": model["id"], "component": c} for c in model["components"][:2]]})
    published = np.asarray(mo_gymnasium.make("deep-sea-treasure-concave-v0").unwrapped
                           .pareto_front(gamma=1.0), dtype=np.float64)
    ref = np.asarray(front["metrics"]["ref_point"])
    hypervolume = float(HV(ref_point=-ref)(-published))  # pymoo minimises
    assert page.locator("#point-count").inner_text() == "10 points" == \
        f"{len(published)} points"
    value = float(page.locator("#hypervolume [data-value]").get_attribute("data-value"))
    assert value == pytest.approx(hypervolume, rel=1e-6)
    assert page.locator("#hypervolume").inner_text() == shown(front["metrics"]["hypervolume"])
    seen = np.array(sorted(tuple(map(float, r[1:3])) for r in rows(page, "#points-table")))
    assert np.allclose(seen, sorted(map(tuple, published.tolist())), rtol=1e-5)
    assert page.locator("#front-plot circle.point").count() == 10
    assert page.locator("#hull").count() == 1

    page.click("#front-plot circle.point[data-point='7']")  # picking a point shows its path
    page.wait_for_selector("#point-path")
    snap(page, "front-picked")
    point = front["points"][7]
    assert rows(page, "#point-path") == [
        [str(t), str(s["state"]), s["action_name"], str(s["next_state"]),
         *map(shown, s["rewards"])] for t, s in enumerate(point["path"])]
    assert page.locator("#points-table tr.picked").inner_text().split()[0] == "7"


def test_a_page_asks_for_the_read_token_and_uses_it(databases, page) -> None:
    with server_with(databases, read_token="s3cret") as srv:
        load(page, f"{srv.base_url}/ui")
        assert page.locator("#token-form").is_visible()
        assert "Unauthorized" in page.locator(".problem").inner_text()
        page.fill("#token-input", "s3cret")
        with page.expect_navigation():
            page.click("#token-form button[type=submit]")
        page.wait_for_selector("body[data-ready=true]")
        assert page.locator("main h1").inner_text() == "0 envs"
        assert not page.locator("#token-form").is_visible()
        # the page itself is open, as /docs is: it holds no data
        assert json.loads(page.evaluate(
            "fetch('/envs').then(r => r.status).then(String)")) == 401


def test_a_name_in_the_url_is_text_in_the_page(server, page) -> None:
    name = "<img src=x onerror=alert(1)>"
    load(page, f"{server.base_url}/ui/envs/{quote(name)}")
    assert page.title() == f"qstore · {name}"
    assert page.locator("main img").count() == 0 and page.locator("head img").count() == 0
    assert "Not found (404)" in page.locator(".problem").inner_text()
