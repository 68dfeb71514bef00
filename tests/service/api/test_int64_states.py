"""State ids are exact up to 2⁶³−1 on every path: NDJSON in, both drivers, numpy, JSON out.

A float64 holds every integer only up to 2⁵³: ids routed through one collapse (2⁵³ + 1 reads
as 2⁵³), and a compose then answers ``no-path`` where a 2-step path exists.
"""

from __future__ import annotations

import pytest

from tests.helpers import ndjson, post_edges, stored_edges
from tests.service.api.store_helpers import new_model, register

TOP = 2**63 - 1


@pytest.mark.parametrize(("base", "n_actions"), [(2**53 - 1, 2), (2**53, 2), (TOP - 3, 1)],
                         ids=["2^53-1", "2^53", "2^63-4"])
def test_a_two_step_path_at_large_ids_composes_exactly(client, server, new_name, base,
                                                      n_actions):
    http = client.http
    env = new_name("big")
    a, b, c = base, base + 1, base + 2
    register(http, env, n_states=c + 1, n_actions=n_actions, goals=[c], start=a)
    model = new_model(http, env)["id"]
    edges = [{"src": a, "action": 0, "dst": b, "q": 2.0, "reward": 1.0},
             {"src": b, "action": 0, "dst": c, "q": 1.0, "reward": 1.0}]
    if n_actions > 1:  # a sibling one id away: what a float64 would merge with b
        edges.append({"src": a, "action": 1, "dst": a, "q": 0.0, "reward": -1.0})
    assert post_edges(http, model, ndjson(edges)).status_code == 200
    stored = stored_edges(server.database_url, model)
    assert [(s, act, d) for s, act, d, *_ in stored] == sorted(
        (e["src"], e["action"], e["dst"]) for e in edges)
    client.seal(model)
    response = http.post("/compose", json={"env": env, "terms": [{"model": model}]})
    assert response.status_code == 200, response.text
    out = response.json()
    assert [(s["state"], s["next_state"]) for s in out["path"]] == [(a, b), (b, c)]
    assert out["return"] == 2.0 and out["reached_goal"] is True
    page = http.get(f"/models/{model}/edges").json()["items"]
    assert [(e["src"], e["dst"]) for e in page] == [(e["src"], e["dst"]) for e in sorted(
        edges, key=lambda e: (e["src"], e["action"]))]
