"""On the env's own model (``dynamics: "true"``) nothing was recorded, and no guarantee says
anything was: not of a compose, not of a front, on deterministic or stochastic dynamics."""

from __future__ import annotations

import pytest

from app.service.compose import TRUE_MODEL_NOTE

RECORDED_WORDS = ("recorded", "least-visited", "P̂", "stored graph")


def _grid_terms(client, name: str, params: dict[str, object]) -> None:
    r = client.http.post("/envs", json={"name": name, "kind": "grid", "params": params})
    assert r.status_code == 201, r.text
    for task in ("path", "gold"):  # nothing recorded: the terms name the env's rewards
        model = client.http.post(f"/envs/{name}/models", json={
            "task": task, "algorithm": "external", "gamma": 1.0}).json()["id"]
        client.seal(model)


@pytest.mark.parametrize("slip", [0.0, 0.2], ids=["deterministic", "stochastic"])
def test_no_guarantee_on_the_true_model_speaks_of_recorded_edges(client, new_name,
                                                                  slip: float) -> None:
    name = new_name("truegrid")
    _grid_terms(client, name, {"size": 3, "moves": 2, "slip": slip})
    terms = [{"model": "path@latest"}, {"model": "gold@latest"}]
    answers = []
    for solver in ("exact", "scratch"):
        r = client.http.post("/compose", json={
            "env": name, "terms": [{**t, "weight": 1.0} for t in terms], "solver": solver,
            "dynamics": "true"})
        assert r.status_code == 200, r.text
        answers.append(r.json()["guarantee"])
    for kind in ("pareto", "convex"):
        r = client.http.post("/front", json={"env": name, "terms": terms, "kind": kind,
                                             "dynamics": "true"})
        assert r.status_code == 200, r.text
        answers.append(r.json()["guarantee"])
    for guarantee in answers:
        assert guarantee.endswith(TRUE_MODEL_NOTE)
        assert not [w for w in RECORDED_WORDS if w in guarantee], guarantee
