"""Caps decided from what is registered are checked before the work: a compose on an env's own
model past the exact solver's table or the work cap is refused from the model's shape, before
its graph is built (the graph cache stays cold); ``POST /envs`` with a taken name is a 409
before the env is built; an import builds off the threads the reads share."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import httpx
import pytest

from tests.helpers import assert_problem, unique_name
from tests.service.api.live import MB, live_server_fixtures, peak
from tests.service.api.store_helpers import new_model, register

# four moves on a 12-grid: a state is a cell and the golds collected, 147 456 of them (142 336
# reached from the start), with cycles; the exact solver's table holds 5·10⁷ entries, so
# horizon 400 (401 × 142 336 = 5.7·10⁷) is past it and 300 (4.3·10⁷) is not
GRID = {"size": 12, "moves": 4}
REACHED = 142_336


server, http = live_server_fixtures("before", timeout=120)


def compose(http: httpx.Client, env: str, model: int, horizon: int, **extra: object
            ) -> httpx.Response:
    return http.post("/compose", json={"env": env, "terms": [{"model": model}],
                                       "dynamics": "true", "horizon": horizon, **extra})


def test_a_true_compose_past_a_cap_is_refused_before_its_graph_is_built(http):
    env = unique_name("rooms")
    r = http.post("/envs", json={"name": env, "kind": "grid", "params": GRID})
    assert r.status_code == 201, r.text
    model = new_model(http, env, task="path")["id"]
    assert http.post(f"/models/{model}/seal").status_code == 200

    t0 = time.perf_counter()
    table = compose(http, env, model, 400)
    refused_s = time.perf_counter() - t0
    problem = assert_problem(table, 422, limit="horizon")
    assert f"horizon 400 × {REACHED} states" in problem["detail"]
    # 100 vectors × 300 steps × 518 144 edges: past QSTORE_MAX_SOLVE_WORK (10⁹)
    batch = compose(http, env, model, 300, weights=[[1.0]] * 100)
    problem = assert_problem(batch, 422, limit="max_solve_work")
    assert problem["estimate"] == 100 * 300 * 518_144

    # neither refusal built the graph: the first compose that fits builds it
    first = compose(http, env, model, 300)
    assert first.status_code == 200, first.text
    stats = first.json()["stats"]
    assert not stats["cache_hit"] and stats["states"] == REACHED
    assert compose(http, env, model, 300).json()["stats"]["cache_hit"]
    # and took longer than the refusal, measured in the same run
    assert refused_s * 1000 < stats["total_ms"], (refused_s, stats["total_ms"])


def test_a_taken_name_is_a_409_before_the_env_is_built(server, http):
    """A 10⁶-state grid with slip costs ≈ 1 GB and seconds to build; under a taken name it is
    never built."""
    name = unique_name("taken")
    register(http, name, n_states=4, n_actions=2, goals=[3])
    with peak(server) as memory:
        r = http.post("/envs", json={"name": name, "kind": "grid",
                                     "params": {"size": 1000, "slip": 0.1}})
    assert_problem(r, 409, name=name)
    assert memory.growth < 20 * MB, memory.growth / MB
    assert http.get(f"/envs/{name}").json()["n_states"] == 4


def test_an_import_leaves_the_read_threads_free(server, http):
    """While an env builds (a 600-grid with slip: 360 000 states, seconds), reads answer."""
    name = unique_name("slow-import")
    done: dict[str, float] = {}

    def importing() -> None:
        t0 = time.perf_counter()
        with httpx.Client(base_url=server.base_url, timeout=300) as client:
            r = client.post("/envs", json={"name": name, "kind": "grid",
                                           "params": {"size": 600, "slip": 0.1}})
        assert r.status_code == 201, r.text
        done["import_s"] = time.perf_counter() - t0

    worker = threading.Thread(target=importing)
    worker.start()
    reads = []
    while worker.is_alive():
        t0 = time.perf_counter()
        assert http.get("/envs").status_code == 200
        reads.append(time.perf_counter() - t0)
    worker.join()
    assert "import_s" in done and len(reads) >= 3, (done, reads)
    assert max(reads) < done["import_s"] / 3, (max(reads), done)


@pytest.mark.slow
def test_four_room_past_the_table_is_a_422_within_2_s(http):
    """The issue's case, measured: MO-Gymnasium's four-room (692 224 state ids, 598 016
    reached) at horizon 200 on its own model. The import enumerates it (about a minute);
    the compose after it is refused from the model's shape."""
    pytest.importorskip("mo_gymnasium")
    env = unique_name("four-room")
    r = http.post("/envs", json={"name": env, "kind": "mo-gymnasium",
                                 "params": {"id": "four-room-v0"}}, timeout=600)
    assert r.status_code == 201, r.text
    component = r.json()["reward_names"][0]
    model = new_model(http, env, task="recorded", components=r.json()["reward_names"])["id"]
    assert http.post(f"/models/{model}/seal").status_code == 200
    t0 = time.perf_counter()
    response = http.post("/compose", json={
        "env": env, "terms": [{"model": model, "component": component}],
        "dynamics": "true", "horizon": 200})
    took = time.perf_counter() - t0
    problem = assert_problem(response, 422, limit="horizon")
    assert "horizon 200 × 598016 states" in problem["detail"]
    assert took <= 2.0, took


def test_costly_work_logs_that_it_started_and_its_size(databases, tmp_path):
    """``qstore serve`` logs an env's build and a cold graph's build, at their start and with
    their size, on its own stderr."""
    from app.sdk.client import wait_until_up
    from app.sdk.server_process import free_port

    port, log = free_port(), tmp_path / "serve.log"
    cmd = [sys.executable, "-m", "app.cli", "serve", "--database-url", databases.new("logs"),
           "--host", "127.0.0.1", "--port", str(port), "--log-level", "info"]
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        try:
            base = f"http://127.0.0.1:{port}"
            wait_until_up(base, timeout=90)
            with httpx.Client(base_url=base, timeout=120) as http:
                env = unique_name("logged")
                r = http.post("/envs", json={"name": env, "kind": "grid", "params": GRID})
                assert r.status_code == 201, r.text
                model = new_model(http, env, task="path")["id"]
                assert http.post(f"/models/{model}/seal").status_code == 200
                assert compose(http, env, model, 300).status_code == 200
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    text = log.read_text()
    assert "building env grid" in text and "(up to 1000000 states)" in text
    assert "built env grid" in text and "147456 states × 4 actions" in text
    assert f"building the graph of env {env} (true dynamics), models [{model}]" in text
    assert f"{REACHED} states, 518144 edges" in text
