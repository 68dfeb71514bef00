"""Small requests that used to cost a lot: each is answered within its cap, and the server's
peak memory grows by less than 100 MB for it (measured on the live server's own process)."""

from __future__ import annotations

import io
import json
import threading
import time
import zipfile

import httpx
import numpy as np
import pytest
from numpy.lib import format as npy_format

from tests.helpers import assert_problem, ndjson, post_edges
from tests.service.api.live import MB, live_server_fixtures, peak
from tests.service.api.store_helpers import new_model, npz, put_table, register

MAX_GROWTH = 100 * MB

server, http = live_server_fixtures("costly")


def test_reward_recovery_grows_with_the_edges_not_the_largest_id(server, http):
    far = 2**40
    register(http, "far", n_states=far + 1, n_actions=1, goals=[far])
    model = new_model(http, "far")["id"]
    assert post_edges(http, model, ndjson([{"src": 0, "action": 0, "dst": far, "q": 3.0}])
                      ).status_code == 200
    assert http.post(f"/models/{model}/seal").status_code == 200
    with peak(server) as memory:
        response = http.post("/compose", json={"env": "far", "terms": [{"model": model}]})
    assert response.status_code == 200, response.text
    out = response.json()
    assert [(s["state"], s["next_state"], s["reward"]) for s in out["path"]] == [(0, far, 3.0)]
    assert out["stats"]["rewards_recovered"] == [True]
    assert memory.growth < MAX_GROWTH, memory.growth / MB


def _npz_of_zeros(shape: tuple[int, int]) -> bytes:
    """A deflated ``.npz`` holding a zero ``q`` of ``shape``, written a piece at a time (a
    few hundred KiB that inflate to ``8 · shape`` bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf, \
            zf.open("q.npy", "w", force_zip64=True) as fp:
        npy_format.write_array_header_1_0(fp, {"descr": "<f8", "fortran_order": False,
                                               "shape": shape})
        zeros = bytes(8 * MB)
        left = 8 * shape[0] * shape[1]
        while left:
            fp.write(zeros[:min(left, len(zeros))])
            left -= min(left, len(zeros))
    return buf.getvalue()


def test_a_deflated_table_for_a_huge_env_is_refused_before_it_is_inflated(server, http):
    shape = (20_000_000, 2)
    register(http, "bomb", n_states=shape[0], n_actions=shape[1], goals=[1])
    model = new_model(http, "bomb")["id"]
    body = _npz_of_zeros(shape)
    assert len(body) < 2 * MB
    with peak(server) as memory:
        response = put_table(http, model, body)
    assert_problem(response, 413, limit="max_qtable_entries")
    assert memory.growth < MAX_GROWTH, memory.growth / MB


@pytest.fixture
def small(http) -> int:
    name = f"small-{time.monotonic_ns()}"
    register(http, name, n_states=2, n_actions=2, goals=[1])
    return int(new_model(http, name)["id"])


def test_an_npz_with_a_member_twice_is_refused(http, small):
    q = np.ones((2, 2))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf, pytest.warns(UserWarning, match="Duplicate name"):
        for _ in range(2):
            member = io.BytesIO()
            np.save(member, q)
            zf.writestr("q.npy", member.getvalue())
    body = assert_problem(put_table(http, small, buf.getvalue()), 422, field="q")
    assert "more than once" in body["detail"]


def test_an_npz_member_larger_than_its_header_says_is_refused(http, small):
    member = io.BytesIO()
    np.save(member, np.ones((2, 2)))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("q.npy", member.getvalue() + bytes(4 * MB))  # trailing data to inflate
    body = assert_problem(put_table(http, small, buf.getvalue()), 422, field="q")
    assert "declares" in body["detail"]
    good = npz(compressed=True, q=np.ones((2, 2)), next_state=np.array([[1, -1], [-1, -1]]))
    assert put_table(http, small, good).status_code == 200


def test_a_next_state_past_64_bits_is_named_as_sent(http, small):
    table = {"q": [[1.0, 2.0], [0.0, 0.0]], "next_state": [[2**70, -1], [-1, -1]]}
    body = assert_problem(put_table(http, small, table), 422, field="next_state", index=[0, 0])
    assert str(2**70) in body["detail"] and "out of the env's range" in body["detail"]


def test_a_json_table_is_parsed_off_the_event_loop(server, http):
    n = 400_000
    register(http, "wide", n_states=n, n_actions=2, goals=[n - 1])
    model = new_model(http, "wide")["id"]
    table = json.dumps({"q": [[0.123456789, 0.987654321]] * n,
                        "next_state": [[-1, -1]] * n}).encode()
    answered: list[float] = []

    def health() -> None:
        time.sleep(0.3)  # the upload is being parsed by now
        with httpx.Client(base_url=server.base_url) as other:
            t0 = time.monotonic()
            assert other.get("/health").status_code == 200
            answered.append(time.monotonic() - t0)

    probe = threading.Thread(target=health)
    probe.start()
    t0 = time.monotonic()
    response = http.put(f"/models/{model}/qtable", content=table,
                        headers={"Content-Type": "application/json"})
    took = time.monotonic() - t0
    probe.join()
    assert response.status_code == 200, response.text
    assert answered and answered[0] < 1.0, (answered, took)


def test_a_deep_subgraph_walk_is_refused_by_its_cap(http):
    register(http, "chain", n_states=10, n_actions=1, goals=[9])
    body = assert_problem(http.get("/envs/chain/subgraph", params={"depth": 50_000}), 422,
                          limit="max_subgraph_depth", field="depth")
    assert "1000" in body["detail"]
    assert http.get("/envs/chain/subgraph", params={"depth": 1000}).status_code == 200


def test_grid_params_bigger_than_the_env_are_not_built(server, http):
    """A 4-state env registered as ``kind: grid, size: 3000``: a scratch compose needs the
    env's simulator, and a grid of 9·10⁶ states cannot be this env: it is never built."""
    register(http, "posing", n_states=4, n_actions=2, goals=[3], kind="grid",
             params={"size": 3000})
    model = new_model(http, "posing")["id"]
    lines = [{"src": 0, "action": 0, "dst": 1, "q": 1.0, "reward": 1.0},
             {"src": 1, "action": 0, "dst": 3, "q": 1.0, "reward": 1.0}]
    assert post_edges(http, model, ndjson(lines)).status_code == 200
    assert http.post(f"/models/{model}/seal").status_code == 200
    with peak(server) as memory:
        t0 = time.monotonic()
        response = http.post("/compose", json={"env": "posing", "terms": [{"model": model}],
                                               "solver": "scratch"})
        took = time.monotonic() - t0
    assert response.status_code == 200, response.text
    # trained in the stored graph: the params' grid is not the env
    assert response.json()["stats"]["solver_stats"]["simulator"] == "stored-graph"
    assert memory.growth < MAX_GROWTH, memory.growth / MB
    assert took < 30, took


def test_a_gymnasium_layout_past_the_state_cap_is_refused_before_it_is_built(server, http):
    """A FrozenLake ``desc`` of 1.1·10⁶ cells is a 4 MB body; its constructor would build a
    ``P`` entry per cell and action (gigabytes) before the importer could count a state."""
    pytest.importorskip("gymnasium")
    rows = ["S" + "F" * 999] + ["F" * 1000] * 1098 + ["F" * 999 + "G"]
    body = {"name": "huge-lake", "kind": "gymnasium",
            "params": {"id": "FrozenLake-v1", "kwargs": {"desc": rows}}}
    with peak(server) as memory:
        response = http.post("/envs", json=body)
    problem = assert_problem(response, 422, limit="max_env_states", field="params.kwargs")
    assert "1100000 cells" in problem["detail"]
    assert memory.growth < MAX_GROWTH, memory.growth / MB
    assert http.get("/envs/huge-lake").status_code == 404
