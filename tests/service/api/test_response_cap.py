"""``QSTORE_MAX_RESPONSE_BYTES``: a batch whose paths pass it is refused before its answer is
made, without the server's process growing by the cap (measured on the live process)."""

from __future__ import annotations

import numpy as np

from tests.helpers import assert_problem, unique_name
from tests.service.api.live import MB, live_server_fixtures, peak
from tests.service.api.store_helpers import new_model

CAP = 16 * MB
SIZE = 200
"""A right/down 200-grid: every path from the corner to the target has 398 steps; 10⁴
vectors × its 79 600 edges are within QSTORE_MAX_SOLVE_WORK."""


server, http = live_server_fixtures("answers", timeout=300,
                                    env={"QSTORE_MAX_RESPONSE_BYTES": str(CAP)})


def test_a_batch_past_the_response_cap_is_refused_before_it_is_made(server, http):
    env = unique_name("wide")
    r = http.post("/envs", json={"name": env, "kind": "grid", "params": {"size": SIZE}})
    assert r.status_code == 201, r.text
    models = []
    for task in ("path", "gold"):
        models.append(new_model(http, env, task=task)["id"])
        assert http.post(f"/models/{models[-1]}/seal").status_code == 200
    terms = [{"model": m} for m in models]
    one = http.post("/compose", json={"env": env, "terms": terms, "dynamics": "true"})
    assert one.status_code == 200, one.text  # the graph built and cached
    assert len(one.json()["path"]) == 2 * (SIZE - 1)

    weights = np.random.default_rng(0).uniform(-1, 1, (10_000, 2)).round(6).tolist()
    with peak(server) as memory:
        r = http.post("/compose", json={"env": env, "terms": terms, "dynamics": "true",
                                        "weights": weights})
    problem = assert_problem(r, 422, limit="max_response_bytes")
    assert str(CAP) in problem["detail"] and "10000 weight vectors" in problem["detail"]
    assert problem["bytes"] > CAP
    assert memory.growth < CAP, memory.growth / MB

    # ``fits`` bounds what may fit (from the least a step takes); half of it fits
    fits = problem["fits"]
    assert 0 < fits < 10_000 and f"no more than {fits} fit" in problem["detail"]
    ok = http.post("/compose", json={"env": env, "terms": terms, "dynamics": "true",
                                     "weights": weights[:fits // 2]})
    assert ok.status_code == 200, ok.text
    assert len(ok.content) <= CAP and len(ok.json()["results"]) == fits // 2
    over = http.post("/compose", json={"env": env, "terms": terms, "dynamics": "true",
                                       "weights": weights[:fits + 1]})
    assert_problem(over, 422, limit="max_response_bytes")
