"""Batch compose (``weights``), ``POST /front`` and solver ``ccs`` on a live server, on both
databases: answers against one-by-one composes and brute force, and every bad input a 4xx
that stores nothing."""

from __future__ import annotations

import numpy as np
import pytest

from app.contract.compose import BatchComposeResponse
from app.contract.fronts import FrontResponse
from app.envs import registry
from tests.helpers import assert_problem, stored_counts
from tests.randgraphs import Problem, all_paths
from tests.service.api.test_compose import DAG, post, register
from tests.solvers.fronts.brute import (
    close,
    convex_subset,
    pareto_subset,
    random_front_problem,
    same_sets,
)


@pytest.fixture
def dag(client, new_name):
    """The DAG of test_compose: Pareto paths (7, 1), (2, 5), (0, 5) dominated by (2, 5)…"""
    env = new_name("fdag")
    register(client, env, 7, [6])
    a = post(client, env, 7, [(s, x, d, ra) for s, x, d, ra, _ in DAG], "a")
    b = post(client, env, 7, [(s, x, d, rb) for s, x, d, _, rb in DAG], "b")
    return env, a, b


def ok(client, path, body):
    response = client.http.post(path, json=body)
    assert response.status_code == 200, response.text
    return response.json()


def bad(client, server, path, status, body, **fields):
    before = stored_counts(server.database_url)
    problem = assert_problem(client.http.post(path, json=body), status, **fields)
    assert stored_counts(server.database_url) == before
    return problem


# -- batch compose -----------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["exact", "greedy-k", "ccs"])
def test_batch_answers_equal_one_by_one_answers(client, dag, solver) -> None:
    env, a, b = dag
    rng = np.random.default_rng(1)
    low = 0.0 if solver == "ccs" else -2.0
    weights = np.round(rng.uniform(low, 3.0, size=(40, 2)), 3).tolist()
    weights += [[1.0, 1.0], [0.0, 0.0], [2.5, 0.0]]
    batch = ok(client, "/compose", {"env": env, "terms": [{"model": a}, {"model": "b@latest"}],
                                    "weights": weights, "solver": solver})
    assert batch["terms"] == [{"model": a, "task": "a", "ref": None, "component": None,
                               "name": None},
                              {"model": b, "task": "b", "ref": "b@latest", "component": None,
                               "name": None}]
    assert batch["stats"]["vectors"] == len(weights) == len(batch["results"])
    BatchComposeResponse.model_validate(batch)  # the body is what the schema says
    for w, result in zip(weights, batch["results"], strict=True):
        one = ok(client, "/compose", {"env": env, "solver": solver,
                                      "terms": [{"model": a, "weight": w[0]},
                                                {"model": "b@latest", "weight": w[1]}]})
        assert result["weights"] == w
        assert result["return"] == pytest.approx(one["return"], abs=1e-9)
        assert result["term_returns"] == pytest.approx([t["return"] for t in one["term_returns"]])
        if solver != "ccs":  # ccs may pick another of equally good paths
            assert result["path"] == one["path"]
        assert result["reached_goal"] == one["reached_goal"]
        assert (result["guarantee"] or batch["guarantee"]) == one["guarantee"]


@pytest.mark.parametrize("kind", ["names", "grid"])
def test_batch_paths_are_single_composes_paths_with_names_and_observations(
        client, new_name, kind) -> None:
    # a batch writes its paths' JSON from templates: action names that JSON escapes or that
    # hold '%' (the template's own marker), and a kind's observations, come out as one by one
    env = new_name("fnames")
    if kind == "names":
        names = ['50% "left" \\ %b', "→ %%s\n"]
        r = client.http.post("/envs", json={"name": env, "n_states": 7, "n_actions": 2,
                                            "goals": [6], "horizon": 20, "action_names": names})
        assert r.status_code == 201, r.text
        models = [post(client, env, 7, [(s, x, d, ra) for s, x, d, ra, _ in DAG], "a"),
                  post(client, env, 7, [(s, x, d, rb) for s, x, d, _, rb in DAG], "b")]
    else:
        r = client.http.post("/envs", json={"name": env, "kind": "grid", "params": {"size": 4}})
        assert r.status_code == 201, r.text
        mdp = registry.build("grid", {"size": 4}).mdp
        models = [post(client, env, mdp.n_states, [
            (int(s), int(a), int(mdp.next_state[s, a]), float(mdp.rewards[task][s, a]))
            for s, a in zip(*np.nonzero(mdp.next_state >= 0), strict=True)], task, gamma=1.0)
            for task in ("path", "gold")]
    rng = np.random.default_rng(2)
    weights = np.round(rng.uniform(-2.0, 3.0, size=(25, 2)), 3).tolist()
    batch = ok(client, "/compose", {"env": env, "terms": [{"model": m} for m in models],
                                    "weights": weights})
    steps = 0
    for w, result in zip(weights, batch["results"], strict=True):
        one = ok(client, "/compose", {"env": env, "terms": [
            {"model": m, "weight": x} for m, x in zip(models, w, strict=True)]})
        assert result["path"] == one["path"]
        steps += len(one["path"])
    assert steps
    seen = {(s["action_name"], s["observation"] is None) for r in batch["results"]
            for s in r["path"]}
    assert all(a is not None and (o if kind == "names" else not o) for a, o in seen)


def test_batch_bad_inputs_are_422s_naming_what(client, server, dag, monkeypatch) -> None:
    env, a, b = dag
    terms = [{"model": a}, {"model": b}]
    p = bad(client, server, "/compose", 422,
            {"env": env, "terms": terms, "weights": [[1, 1], [1, 2, 3], [1]]},
            field="weights.1", index=1)
    assert "weight vector 1 has 3 weights for 2 terms" in p["detail"]
    p = bad(client, server, "/compose", 422,
            {"env": env, "terms": [{"model": a, "weight": 1}, {"model": b}],
             "weights": [[1, 1]]}, field="terms.0.weight")
    assert "leave the terms' weights out" in p["detail"]
    bad(client, server, "/compose", 422, {"env": env, "terms": terms, "weights": []},
        field="weights")
    raw = (f'{{"env": "{env}", "terms": [{{"model": {a}}}, {{"model": {b}}}], '
           '"weights": [[1, NaN]]}')
    assert_problem(client.http.post("/compose", content=raw,
                                    headers={"content-type": "application/json"}), 422)
    p = bad(client, server, "/compose", 422, {"env": env, "terms": terms,
                                              "weights": [[1, 1]] * 10_001},
            limit="max_weights")
    assert "10001 weight vectors" in p["detail"]
    p = bad(client, server, "/compose", 422,
            {"env": env, "terms": terms, "weights": [[1, 1], [1, -1]], "solver": "ccs"},
            limit="negative_weight")
    assert "weight vector 1" in p["detail"]


# -- POST /front -------------------------------------------------------------------------------


def post_problem(client, new_name, p: Problem) -> tuple[str, list[int]]:
    env = new_name("front")
    n_states = max([*p.states, *p.goals]) + 1
    response = client.http.post("/envs", json={
        "name": env, "n_states": n_states, "n_actions": p.n_actions, "start": p.start,
        "goals": list(p.goals), "horizon": max(1, p.horizon)})
    assert response.status_code == 201, response.text
    models = [post(client, env, n_states, [(s, a, p.base[(s, a)], r) for (s, a), r in t.items()],
                   f"t{i}") for i, t in enumerate(p.term_edges)]
    return env, models


def test_fronts_equal_brute_force(client, new_name) -> None:
    rng = np.random.default_rng(21)
    checked = 0
    for i in range(200):
        p = random_front_problem(rng, 2 + i % 3, bool(i % 2), max_states=8)
        if p.horizon < 1 or not p.goals:
            continue
        paths = all_paths(p)
        vectors = [r for _, r in paths]
        if len(pareto_subset(vectors)) < 2:
            continue
        env, models = post_problem(client, new_name, p)
        body = {"env": env, "terms": [{"model": m} for m in models], "gamma": p.gamma}
        pareto = ok(client, "/front", {**body, "kind": "pareto"})
        FrontResponse.model_validate(pareto)
        assert pareto["kind"] == "pareto" and pareto["stats"]["points"] == len(pareto["points"])
        assert same_sets([pt["returns"] for pt in pareto["points"]], pareto_subset(vectors))
        for pt in pareto["points"]:
            per_step = np.array([s["rewards"] for s in pt["path"]]).reshape(-1, len(models))
            ret = (per_step * p.gamma ** np.arange(len(per_step))[:, None]).sum(axis=0)
            assert close(ret, pt["returns"]) and pt["weight"] is None
            assert (not pt["path"] and p.start in p.goals) or pt["path"][-1]["next_state"] \
                in p.goals
        convex = ok(client, "/front", {**body, "kind": "convex"})
        assert same_sets([pt["returns"] for pt in convex["points"]], convex_subset(vectors))
        assert convex["stats"]["solver_stats"]["oracle_calls"] >= len(convex["points"])
        for pt in convex["points"]:
            w = np.asarray(pt["weight"])
            assert close(float(w @ np.asarray(pt["returns"])),
                         max(float(w @ np.asarray(v)) for v in vectors))
        metrics = pareto["metrics"]
        assert metrics["eum_weights"] == 50 and metrics["sparsity"] >= 0
        checked += 1
        if checked == 6:
            break
    assert checked == 6


def test_front_of_the_dag_and_its_metrics(client, dag) -> None:
    env, a, b = dag
    body = {"env": env, "terms": [{"model": a}, {"model": b}], "ref_point": [0, 0]}
    pareto = ok(client, "/front", {**body, "kind": "pareto"})
    # paths (7, -1), (7, 1), (0, 5), (2, 5): the Pareto front is (7, 1) and (2, 5)
    assert sorted(tuple(pt["returns"]) for pt in pareto["points"]) == [(2.0, 5.0), (7.0, 1.0)]
    m = pareto["metrics"]
    assert m["ref_point"] == [0.0, 0.0]
    if m["hypervolume"] is not None:  # with the extra 'fronts'
        assert m["hypervolume"] == pytest.approx(2 * 5 + 5 * 1)
    convex = ok(client, "/front", {**body, "kind": "convex"})
    assert sorted(tuple(pt["returns"]) for pt in convex["points"]) == [(2.0, 5.0), (7.0, 1.0)]
    # the CCS is now cached: solver ccs answers from it
    ccs = ok(client, "/compose", {"env": env, "solver": "ccs",
                                  "terms": [{"model": a, "weight": 1},
                                            {"model": b, "weight": 1}]})
    assert ccs["return"] == 8.0 and ccs["stats"]["solver_stats"]["ccs_cached"] is True


def test_front_bad_inputs(client, server, dag) -> None:
    env, a, b = dag
    terms = [{"model": a}, {"model": b}]
    p = bad(client, server, "/front", 422, {"env": env, "terms": [{"model": a}],
                                            "kind": "pareto"}, field="terms")
    assert "at least 2 objectives" in p["detail"]
    bad(client, server, "/front", 422, {"env": env, "terms": [{"model": a, "weight": 2},
                                                              {"model": b}], "kind": "convex"},
        field="terms.0.weight")
    bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "both"})
    bad(client, server, "/front", 422, {"env": env, "terms": terms})
    bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "pareto",
                                        "ref_point": [0]}, field="ref_point")
    p = bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "pareto",
                                            "max_points": 1}, limit="max_points")
    assert "2 points" in p["detail"]
    bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "convex",
                                        "max_points": 1}, limit="max_points")
    bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "pareto",
                                        "max_points": 10_001}, limit="max_front_points")
    bad(client, server, "/front", 404, {"env": "no-such-env", "terms": terms,
                                        "kind": "pareto"})
    bad(client, server, "/front", 422, {"env": env, "terms": terms, "kind": "pareto",
                                        "goals": [5]}, reason="no-path")


def test_cli_front_prints_the_table_and_draws_it(client, server, dag, tmp_path, capsys) -> None:
    import app.cli as cli

    env, a, _ = dag
    png = tmp_path / "front.png"
    cli.main(["front", "--server", server.base_url, "--env", env, "--term", str(a),
              "--term", "b@latest", "--kind", "convex", "--plot", str(png)])
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line[:1].isdigit()]
    assert sorted((float(r[1]), float(r[2])) for r in rows) == [(2.0, 5.0), (7.0, 1.0)]
    assert "convex front: 2 points" in out and "b@latest" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        cli.main(["front", "--server", server.base_url, "--env", env, "--term", str(a)])
    assert "at least 2 objectives" in capsys.readouterr().err


def test_a_front_over_one_vector_reward_models_components(client, dag, new_name) -> None:
    """The DAG's two rewards as the components of one model: the same fronts as two models."""
    from tests.helpers import ndjson, post_edges

    env, a, b = dag
    other = new_name("fvec")
    register(client, other, 7, [6])
    created = client.http.post(f"/envs/{other}/models", json={
        "task": "both", "algorithm": "external", "gamma": 1.0, "components": ["a", "b"]})
    assert created.status_code == 201, created.text
    model = created.json()["id"]
    body = ndjson({"src": s, "action": x, "dst": d, "reward": [ra, rb], "visits": 1}
                  for s, x, d, ra, rb in DAG)
    assert post_edges(client.http, model, body).status_code == 200
    client.seal(model)
    for kind in ("pareto", "convex"):
        two = ok(client, "/front", {"env": env, "kind": kind,
                                    "terms": [{"model": a}, {"model": b}]})
        one = ok(client, "/front", {"env": other, "kind": kind,
                                    "terms": [{"model": model, "component": "a"},
                                              {"model": "both@latest", "component": "b"}]})
        assert [p["returns"] for p in one["points"]] == [p["returns"] for p in two["points"]]
        assert [t["component"] for t in one["terms"]] == ["a", "b"]
    batch = ok(client, "/compose", {"env": other, "weights": [[1, 0], [0, 1]],
                                    "terms": [{"model": model, "component": "a"},
                                              {"model": model, "component": "b"}]})
    assert [r["return"] for r in batch["results"]] == [7.0, 5.0]
