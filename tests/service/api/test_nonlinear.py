"""Non-linear objectives in ``POST /compose`` on a live server, on both databases: per-step
``reward`` expressions and ``utility`` maximisation against brute-force path enumeration on
random graphs (DAGs and cycles, 2–3 terms), on a stochastic model, batches against single
composes, and bad input as 422s naming the field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main as cli
from app.contract.compose import BatchComposeResponse, ComposeResponse
from app.core.expressions import parse
from app.sdk.client import Client
from tests.helpers import unique_name
from tests.randgraphs import Problem, all_paths
from tests.service.api.test_compose import post
from tests.service.api.test_compose_stochastic import stochastic  # noqa: F401 (a fixture)
from tests.service.api.test_fronts_api import bad, dag, ok, post_problem  # noqa: F401 (dag: a fixture)
from tests.solvers.fronts.brute import close, random_front_problem

REWARDS = {2: ["min(t0, t1)", "t0 * t1", "where(t0 > 0, t0, 2 * t0)"],
           3: ["min(t0, t1) * t2", "where(t0 > 0 and t2 <= 1, t0 * t1, 2 * t0) - abs(t2)",
               "max(t0, t1, t2) ** 2 / 4"]}


def step_values(p: Problem, expression: str, path) -> np.ndarray:
    """The expression on each step of a path, from the problem's own rewards."""
    m = len(p.term_edges)
    rewards = np.array([p.common[(s, a)][1] for s, a, _ in path]).reshape(len(path), m)
    return parse(expression).evaluate({f"t{i}": rewards[:, i] for i in range(m)})


def best_under(p: Problem, expression: str) -> float | None:
    """The best discounted return over every start-to-goal path under the per-step reward."""
    paths = all_paths(p)
    if not paths:
        return None
    return max(float(step_values(p, expression, path) @ p.gamma ** np.arange(len(path)))
               for path, _ in paths)


def chebyshev(values, w, ref) -> np.ndarray:
    return -np.max(np.asarray(w) * (np.asarray(ref) - np.atleast_2d(values)), axis=1)


def problems(seed: int, count: int):
    """Random problems with a path to a goal, terms ``t0…``: DAGs and graphs with cycles."""
    rng = np.random.default_rng(seed)
    found = 0
    for i in range(500):
        p = random_front_problem(rng, 2 + i % 2, bool(i % 3 == 0), max_states=7)
        if p.horizon < 1 or not p.goals or not all_paths(p):
            continue
        yield p
        found += 1
        if found == count:
            return
    raise AssertionError("too few problems")


def test_reward_expressions_equal_brute_force(client, new_name) -> None:
    cyclic = 0
    for p in problems(22, 10):
        cyclic += not p.dag
        env, models = post_problem(client, new_name, p)
        m = len(models)
        body = {"env": env, "terms": [{"model": x} for x in models], "gamma": p.gamma}
        for expression in REWARDS[m]:
            got = ok(client, "/compose", {**body, "reward": expression})
            ComposeResponse.model_validate(got)
            want = best_under(p, expression)
            assert want is not None and close(got["return"], want), (expression, got, want)
            assert got["reward"] == expression and expression in got["guarantee"]
            assert [t["name"] for t in got["term_returns"]] == [f"t{i}" for i in range(m)]
            assert all(t["weight"] is None for t in got["term_returns"])
            path = [(s["state"], s["action"], s["next_state"]) for s in got["path"]]
            steps = step_values(p, expression, path)
            assert close([s["reward"] for s in got["path"]], steps)
            per_term = np.array([p.common[(s, a)][1] for s, a, _ in path]).reshape(-1, m)
            discount = p.gamma ** np.arange(len(path))
            assert close([t["return"] for t in got["term_returns"]], discount @ per_term)
            if p.dag:  # the other solvers that read only rewards reach the same optimum
                for solver in ("ex-nonzero-discount", "ccs"):
                    other = ok(client, "/compose", {**body, "reward": expression,
                                                    "solver": solver})
                    assert close(other["return"], got["return"]), solver
        batch = ok(client, "/compose", {**body, "reward": REWARDS[m]})
        BatchComposeResponse.model_validate(batch)
        assert [t["name"] for t in batch["terms"]] == [f"t{i}" for i in range(m)]
        for result, expression in zip(batch["results"], REWARDS[m], strict=True):
            single = ok(client, "/compose", {**body, "reward": expression})
            assert result["reward"] == expression and result["weights"] is None
            assert result["return"] == single["return"]
            assert result["term_returns"] == [t["return"] for t in single["term_returns"]]
    assert cyclic >= 3


def test_chebyshev_and_monotone_utilities_equal_brute_force(client, new_name) -> None:
    rng = np.random.default_rng(7)
    cyclic = 0
    for p in problems(23, 10):
        cyclic += not p.dag
        env, models = post_problem(client, new_name, p)
        m = len(models)
        vectors = np.array([r for _, r in all_paths(p)])
        body = {"env": env, "terms": [{"model": x} for x in models], "gamma": p.gamma}
        utilities = []
        for _ in range(4):
            w = rng.dirichlet(np.ones(m)) * (rng.random(m) < 0.8)
            w = w if w.any() else np.eye(m)[0]
            ref = None if rng.random() < 0.5 else (vectors.max(axis=0)
                                                   + rng.uniform(-2, 3, m)).tolist()
            utilities.append({"kind": "chebyshev", "weights": w.tolist(),
                              **({} if ref is None else {"ref": ref})})
        for utility in utilities:
            got = ok(client, "/compose", {**body, "utility": utility})
            ComposeResponse.model_validate(got)
            ref = utility.get("ref") or (vectors.max(axis=0) + 1).tolist()
            want = float(chebyshev(vectors, utility["weights"], ref).max())
            assert close(got["return"], want) and close(got["utility"]["value"], want)
            assert close(got["utility"]["ref"], ref) and got["utility"]["kind"] == "chebyshev"
            mine = [t["return"] for t in got["term_returns"]]
            assert close(float(chebyshev(mine, utility["weights"], ref)[0]), want)
            assert all(s["reward"] is None for s in got["path"])
            assert "deterministic paths of the stored graph" in got["guarantee"]
        batch = ok(client, "/compose", {**body, "utility": utilities})
        for result, utility in zip(batch["results"], utilities, strict=True):
            single = ok(client, "/compose", {**body, "utility": utility})
            assert result["return"] == single["return"] and result["weights"] is None
            assert result["utility"] == single["utility"]
        expression = "min(t0, t1)" if m == 2 else "min(t0, t1, 2 * t2) + t2"
        got = ok(client, "/compose", {**body, "utility": expression, "monotone": True})
        names = {f"t{i}": vectors[:, i] for i in range(m)}
        assert close(got["return"], float(parse(expression).evaluate(names).max()))
        assert got["utility"] == {"kind": "expression", "value": got["return"],
                                  "weights": None, "ref": None, "expression": expression,
                                  "front_points": got["utility"]["front_points"]}
    assert cyclic >= 3


def test_stochastic_models_take_a_reward_and_a_utility(client, stochastic) -> None:  # noqa: F811
    env, _, _, ids = stochastic
    body = {"env": env, "terms": [{"model": m} for m in ids], "gamma": 0.9}
    weighted = ok(client, "/compose", {**body, "terms": [{"model": ids[0], "weight": 1.0},
                                                         {"model": ids[1], "weight": -0.5}]})
    linear = ok(client, "/compose", {**body, "reward": "t0 - 0.5 * t1"})
    assert close(linear["expected_return"], weighted["expected_return"])
    assert close(linear["expected_returns"], weighted["expected_returns"])
    assert "mean rewards" in linear["guarantee"]
    front = ok(client, "/front", {**body, "kind": "pareto"})
    points = np.array([pt["returns"] for pt in front["points"]])
    w = [0.3, 0.7]
    got = ok(client, "/compose", {**body, "utility": {"kind": "chebyshev", "weights": w}})
    want = float(chebyshev(points, w, points.max(axis=0) + 1).max())
    assert close(got["return"], want) and close(got["expected_return"], want)
    assert "deterministic stationary policies" in got["guarantee"] and got["policy"]


def test_bad_input_is_a_422_naming_the_field(client, server, dag) -> None:  # noqa: F811
    env, a, b = dag
    terms = [{"model": a}, {"model": b}]
    base = {"env": env, "terms": terms}
    cases = [
        ({"reward": "a + c"}, "reward", "unknown name 'c'"),
        ({"reward": "__import__('os').system('true')"}, "reward", "__import__"),
        ({"reward": "().__class__"}, "reward", "__class__"),
        ({"reward": "a." + "b" * 10}, "reward", "attribute"),
        ({"reward": "a + " * 250 + "b"}, "reward", "more than 1000"),
        ({"reward": "a ** b"}, "reward", "integer literal exponent"),
        ({"reward": "a > b"}, "reward", "where(cond, a, b)"),
        ({"reward": ["a", "b +"]}, "reward.1", "not an expression"),
        ({"reward": "a / (b - b)"}, "reward", "division by zero"),
        ({"reward": "a", "weights": [[1, 1]]}, "weights", "weights beside reward"),
        ({"reward": "a", "terms": [{"model": a, "weight": 1}, {"model": b}]},
         "terms.0.weight", "weight beside reward"),
        ({"reward": "a", "solver": "greedy-k"}, "solver", "reads only rewards"),
        ({"reward": "a", "utility": "a"}, "utility", "not both"),
        ({"reward": "a", "terms": [{"model": a, "name": "x"}, {"model": b, "name": "x"}]},
         "terms.1.name", "distinct names"),
        ({"utility": "min(a, b)"}, "monotone", "monotone: true"),
        ({"utility": "a - 2 * b", "monotone": True}, "utility", "declared monotone"),
        ({"utility": "-a", "monotone": True}, "utility", "declared monotone"),
        ({"utility": "min(a, z)", "monotone": True}, "utility", "unknown name 'z'"),
        ({"utility": {"kind": "chebyshev", "weights": [1]}}, "utility.weights", "1 weights"),
        ({"utility": {"kind": "chebyshev", "weights": [1, -1]}}, "utility.weights",
         "non-negative"),
        ({"utility": [{"kind": "chebyshev", "weights": [1, 0], "ref": [1]}]},
         "utility.0.ref", "ref has 1"),
        ({"utility": {"kind": "chebyshev", "weights": [1, 1]}, "solver": "gpi"}, "solver",
         "exact Pareto front"),
        ({"utility": []}, "utility", "empty"),
    ]
    for extra, field, words in cases:
        problem = bad(client, server, "/compose", 422, {**base, **extra}, field=field)
        assert words in problem["detail"], (extra, problem)
    for field in ("reward", "utility"):
        problem = bad(client, server, "/compose", 422,
                      {**base, field: ["a"] * 10_001, "monotone": True}, limit="max_weights")
        assert "10001 " in problem["detail"] and problem["field"] == field
    # a name matching no identifier, by the schema
    problem = bad(client, server, "/compose", 422,
                  {**base, "terms": [{"model": a, "name": "1x"}, {"model": b}], "reward": "b"})
    assert problem["errors"][0]["field"] == "terms.0.name"


def test_a_name_given_twice_is_a_422_under_every_objective_before_the_graph_loads(
        client, server, dag) -> None:  # noqa: F811
    env, a, b = dag
    twice = [{"model": a, "name": "x"}, {"model": b, "name": "x"}]
    objectives = [
        {"terms": [{**t, "weight": 1.0} for t in twice]},  # a weighted sum echoes the names
        {"terms": twice, "weights": [[1.0, 0.0], [0.0, 1.0]]},
        {"terms": twice, "reward": "x"},
        {"terms": twice, "reward": ["x", "2 * x"]},
        {"terms": twice, "utility": {"kind": "chebyshev", "weights": [1.0, 1.0]}},
        {"terms": twice, "utility": ["x"], "monotone": True},
    ]
    for extra in objectives:
        problem = bad(client, server, "/compose", 422, {"env": env, **extra},
                      field="terms.1.name", term=1, name="x")
        assert "term 1 is named 'x', as term 0 is" in problem["detail"], extra
    # none of them loaded the env's graph: the first compose that runs loads it
    body = {"env": env, "terms": [{"model": a, "name": "x"}, {"model": b, "name": "y"}]}
    first = ok(client, "/compose", body)
    assert first["stats"]["cache_hit"] is False
    assert [t["name"] for t in first["term_returns"]] == ["x", "y"]
    # a weighted sum names no term by default: one model twice, unnamed, still composes
    again = ok(client, "/compose", {"env": env, "terms": [{"model": a}, {"model": a}]})
    assert [t["name"] for t in again["term_returns"]] == [None, None]


def test_names_default_to_the_task_and_a_division_out_of_a_goal_is_never_taken(
        client, new_name) -> None:
    env = new_name("goalout")
    client.http.post("/envs", json={"name": env, "n_states": 3, "n_actions": 1,
                                    "goals": [1], "horizon": 5})
    # the goal's own out-edge divides by zero: a goal is absorbing, so no solve takes it
    num = post(client, env, 3, [(0, 0, 1, 2.0), (1, 0, 2, 1.0)], "num")
    den = post(client, env, 3, [(0, 0, 1, 4.0), (1, 0, 2, 0.0)], "den")
    got = ok(client, "/compose", {"env": env, "terms": [{"model": num}, {"model": den}],
                                  "reward": "num / den"})
    assert got["return"] == 0.5 and [t["name"] for t in got["term_returns"]] == ["num", "den"]


@pytest.mark.parametrize("solver", ["exact", "scratch"])
def test_solvers_reading_only_rewards_accept_a_reward(client, dag, solver) -> None:  # noqa: F811
    env, a, b = dag
    got = ok(client, "/compose", {"env": env, "terms": [{"model": a}, {"model": b}],
                                  "reward": "min(a, b)", "solver": solver})
    assert got["solver"] == solver and got["reached_goal"]


DST_CONCAVE = "deep-sea-treasure-concave-v0"


@pytest.fixture(scope="module")
def dst_concave(server):
    """DST concave imported by id and recorded by ``qstore record`` (random episodes)."""
    pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
    with Client(server.base_url) as client:
        name = unique_name("dst-concave")
        client.request("POST", "/envs", json={"name": name, "kind": "mo-gymnasium",
                                              "params": {"id": DST_CONCAVE}})
        cli(["record", "--server", server.base_url, "--env", name, "--episodes", "5000",
             "--seed", "0", "--policy", "random", "--no-progress"])
        (model,) = client.iter_models(env=name)
        return name, int(model["id"])


def test_a_chebyshev_utility_reaches_every_pareto_point_of_dst_concave(
        client, dst_concave) -> None:
    env, model = dst_concave
    terms = [{"model": model, "component": "treasure"}, {"model": model, "component": "time"}]
    pareto = ok(client, "/front", {"env": env, "terms": terms, "kind": "pareto"})
    convex = ok(client, "/front", {"env": env, "terms": terms, "kind": "convex"})
    points = [tuple(pt["returns"]) for pt in pareto["points"]]
    hull = [tuple(pt["returns"]) for pt in convex["points"]]
    assert len(points) == 10 and len(hull) == 2
    ref = np.max(points, axis=0) + 1
    reached = []
    for point in points:
        w = 1 / (ref - np.asarray(point))  # the point's Chebyshev weights: w_i (z_i − p_i) equal
        got = ok(client, "/compose", {"env": env, "terms": terms, "utility": {
            "kind": "chebyshev", "weights": (w / w.sum()).tolist()}})
        reached.append(tuple(t["return"] for t in got["term_returns"]))
        assert close(reached[-1], point) and got["reached_goal"]
    assert sorted(reached) == sorted(points)
    # and a weighted sum reaches only the convex coverage set's two
    sums = ok(client, "/compose", {"env": env, "terms": [{"model": model, "component": c}
                                                         for c in ("treasure", "time")],
                                   "weights": [[w, 1 - w] for w in np.linspace(0, 1, 101)]})
    assert {tuple(r["term_returns"]) for r in sums["results"]} <= set(hull)


def test_qstore_compose_takes_a_reward_and_utilities(client, server, dag, capsys) -> None:  # noqa: F811
    env, a, b = dag
    base = ["compose", "--server", server.base_url, "--env", env, "--term", str(a),
            "--term", f"second={b}"]
    cli([*base, "--reward", "min(a, second)", "--json"])
    got = json.loads(capsys.readouterr().out)
    want = ok(client, "/compose", {"env": env, "reward": "min(a, second)", "terms": [
        {"model": a}, {"model": b, "name": "second"}]})
    assert got["return"] == want["return"] and got["reward"] == "min(a, second)"
    cli([*base, "--chebyshev", "1,1", "--ref", "10,10"])
    out = capsys.readouterr().out
    assert "utility chebyshev w = 1 1, ref = 10 10" in out and "Pareto points" in out
    cli([*base, "--utility", "min(a, second)", "--monotone", "--json"])
    assert json.loads(capsys.readouterr().out)["utility"]["kind"] == "expression"
    with pytest.raises(SystemExit):
        cli([*base, "--ref", "1,1"])


def test_a_weighted_compose_echoes_the_names_it_is_given(client, dag) -> None:  # noqa: F811
    env, a, b = dag
    terms = [{"model": a, "name": "first", "weight": 1.0}, {"model": b, "weight": 2.0}]
    got = ok(client, "/compose", {"env": env, "terms": terms})
    assert [(t["name"], t["weight"]) for t in got["term_returns"]] == [("first", 1.0),
                                                                        (None, 2.0)]
    batch = ok(client, "/compose", {"env": env, "terms": [{k: v for k, v in t.items()
                                                           if k != "weight"} for t in terms],
                                    "weights": [[1, 2]]})
    assert [t["name"] for t in batch["terms"]] == ["first", None]
    assert batch["results"][0]["term_returns"] == [t["return"] for t in got["term_returns"]]
