"""``POST /front`` past its caps is a 422 within them, whatever the front's shape, on both
databases (issue 18): the two shapes that took 11–47 s before their refusal — a 41-state
cyclic chain with 3 objectives, a 301-state one with 8 — are refused with the cap that bound,
its value and the work done (no more than the cap), and nothing stored; solver ``ccs``, which
computes the same convex coverage set, is refused alike; a front on a grid's own model whose
first round of exact solves is past the cap is refused before its graph is built."""

from __future__ import annotations

import numpy as np
import pytest

from app.service.config import Settings
from app.solvers.fronts.convex import CORNER_WORK
from tests.helpers import assert_problem, stored_counts, unique_name
from tests.service.api.store_helpers import new_model
from tests.shapes import cyclic_chain, post_shape

CAP = Settings().max_front_work

SHAPES = {"chain-41-m3": (3, 40), "chain-301-m8": (8, 300)}
"""Objectives, and the chain's length (its states less one)."""


def refused(client, server, body: dict) -> dict:
    before = stored_counts(server.database_url)
    problem = assert_problem(client.http.post("/front", json=body), 422)
    assert stored_counts(server.database_url) == before
    return problem


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_the_issues_shapes_are_refused_within_the_cap(client, server, name) -> None:
    m, length = SHAPES[name]
    env, terms = post_shape(client.http, cyclic_chain(np.random.default_rng(0), m,
                                                      length=length), vector=True)
    pareto = refused(client, server, {"env": env, "terms": terms, "kind": "pareto"})
    assert pareto["limit"] == "max_front_work" and pareto["cap"] == CAP
    assert 0 < pareto["work"] <= CAP  # the kernel stopped at the cap, not past it
    assert f"QSTORE_MAX_FRONT_WORK = {CAP}" in pareto["detail"]
    assert "fewer objectives" in pareto["detail"] and "shorter horizon" in pareto["detail"]

    body = {"env": env, "terms": terms, "kind": "convex"}
    if name == "chain-41-m3":  # its convex coverage set fits
        ok = client.http.post("/front", json=body)
        assert ok.status_code == 200, ok.text
        assert 0 < ok.json()["stats"]["solver_stats"]["work"] <= CAP
        return
    convex = refused(client, server, body)
    assert convex["limit"] == "max_front_work" and convex["cap"] == CAP
    # its solves stayed within the cap (a last corner computation may have passed it)
    assert convex["work"] - convex.get("corners", 0) * CORNER_WORK <= CAP
    # solver ccs computes the same set: refused alike
    ccs = client.http.post("/compose", json={
        "env": env, "solver": "ccs", "terms": [{**t, "weight": 1.0} for t in terms]})
    assert assert_problem(ccs, 422)["limit"] == "max_front_work"


def test_a_front_on_an_envs_own_model_is_refused_before_its_graph_is_built(client,
                                                                            server) -> None:
    # four moves on a 12-grid: 142 336 states reached, 518 144 edges, with cycles; OLS's
    # first round, 2 exact solves of horizon × edges, is 3.1·10⁸ units at horizon 300
    http = client.http
    env = unique_name("front-grid")
    r = http.post("/envs", json={"name": env, "kind": "grid", "params": {"size": 12,
                                                                         "moves": 4}})
    assert r.status_code == 201, r.text
    models = [new_model(http, env, task=task)["id"] for task in ("path", "gold")]
    for model in models:
        assert http.post(f"/models/{model}/seal").status_code == 200
    terms = [{"model": model} for model in models]
    problem = refused(client, server, {"env": env, "terms": terms, "kind": "convex",
                                       "dynamics": "true", "horizon": 300})
    assert problem["limit"] == "max_front_work" and problem["cap"] == CAP
    assert problem["estimate"] == 2 * 300 * 518_144
    assert "142336 states and 518144 edges" in problem["detail"]
    # the graph was not built: the first compose on it builds it
    first = http.post("/compose", json={"env": env, "dynamics": "true", "horizon": 300,
                                        "terms": [{**t, "weight": 1.0} for t in terms]})
    assert first.status_code == 200, first.text
    assert not first.json()["stats"]["cache_hit"]
