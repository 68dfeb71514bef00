"""``POST /compose`` and ``POST /front`` on a stochastic env over HTTP: a policy on the
estimated model, equal to plain value iteration on the counts posted; refusals as 422s."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from app.service.compose import TRUE_MODEL_NOTE
from tests.helpers import assert_problem, ndjson, post_edges
from tests.stochastic_mdps import Problem, evaluate, kept_model, random_problem, reference


def register(client, name: str, problem: Problem, horizon: int) -> None:
    response = client.http.post("/envs", json={
        "name": name, "n_states": max(problem.states) + 1, "n_actions": problem.n_actions,
        "start": problem.start, "goals": sorted(problem.goals), "horizon": horizon,
        "dynamics": "stochastic"})
    assert response.status_code == 201, response.text


def post_terms(client, env: str, problem: Problem) -> list[int]:
    ids = []
    for i, (counts, rewards) in enumerate(zip(problem.counts, problem.rewards, strict=True)):
        response = client.http.post(f"/envs/{env}/models", json={
            "task": f"t{i}", "algorithm": "external", "gamma": 0.9})
        assert response.status_code == 201, response.text
        model = response.json()["id"]
        q = problem.q[i] if problem.q else {}
        body = ndjson({"src": s, "action": a, "dst": d, "reward": rewards[s, a, d],
                       "visits": n, **({"q": q[s, a]} if (s, a) in q else {})}
                      for (s, a), succ in sorted(counts.items()) for d, n in succ.items())
        assert post_edges(client.http, model, body).status_code == 200
        client.seal(model)
        ids.append(model)
    return ids


def a_problem() -> tuple[Problem, list[float]]:
    """A random model where the optimal policy has a known value and varies by steps left."""
    for seed in range(200):
        problem = random_problem(np.random.default_rng(seed), n_states=7, n_actions=3, terms=2)
        weights = [1.0, -0.5]
        ref = reference(problem, weights, 0.9, 8)
        if ref.value > -math.inf and len({s for s, _ in ref.reached}) > 2:
            return problem, weights
    raise AssertionError("no suitable problem")


@pytest.fixture
def stochastic(client, new_name):
    problem, weights = a_problem()
    env = new_name("slip")
    register(client, env, problem, horizon=8)
    return env, problem, weights, post_terms(client, env, problem)


def terms(ids, weights):
    return [{"model": m, "weight": w} for m, w in zip(ids, weights, strict=True)]


def test_exact_answers_the_optimal_policy_of_the_posted_counts(client, stochastic) -> None:
    env, problem, weights, ids = stochastic
    for gamma in (1.0, 0.9):
        ref = reference(problem, weights, gamma, 8)
        response = client.http.post("/compose", json={
            "env": env, "terms": terms(ids, weights), "gamma": gamma, "seed": 4})
        assert response.status_code == 200, response.text
        body = response.json()
        assert abs(body["expected_return"] - ref.value) <= 1e-9 * max(1.0, abs(ref.value))
        for got, want in zip(body["expected_returns"], ref.term_values, strict=True):
            assert abs(got - want) <= 1e-9 * max(1.0, abs(want))
        assert abs(body["goal_probability"] - ref.goal_probability) <= 1e-9
        rows = body["policy"]
        for s, k in ref.reached:
            own = [r for r in rows if r["state"] == s and r["steps_left"] == k]
            default = [r for r in rows if r["state"] == s and r["steps_left"] is None]
            assert (own or default)[0]["action"] == ref.policy[s, k]
        assert body["min_visits"] >= 1 and "optimal for the estimated model" in body["guarantee"]
        n = body["min_visits"]
        assert f"recorded {n} time{'' if n == 1 else 's'}" in body["guarantee"]
        stats = body["stats"]
        assert stats["stochastic"] is True and stats["state_actions"] >= len(rows) - len(
            [r for r in rows if r["steps_left"] is not None])
        path = body["path"]
        assert path and path[0]["state"] == problem.start and len(path) <= 8
        # the path is one rollout, scored as such; the same seed gives it again
        assert body["return"] == pytest.approx(
            sum(gamma ** t * step["reward"] for t, step in enumerate(path)))
        again = client.http.post("/compose", json={
            "env": env, "terms": terms(ids, weights), "gamma": gamma, "seed": 4}).json()
        assert again["path"] == path


def test_gpi_transfer_greedy_k_answer_policies(client, stochastic) -> None:
    env, problem, weights, ids = stochastic
    best = reference(problem, weights, 1.0, 8).value
    for solver in ("gpi", "transfer", "greedy-k"):
        response = client.http.post("/compose", json={
            "env": env, "terms": terms(ids, weights), "solver": solver, "k": 3})
        if response.status_code == 422:  # no source policy with a known value on this draw
            assert_problem(response, 422)
            assert response.json()["reason"] == "no-path"
            continue
        assert response.status_code == 200, response.text
        body = response.json()
        assert body["policy"] and body["expected_return"] <= best + 1e-9
        if solver == "greedy-k":  # k = |A|: exact
            assert abs(body["expected_return"] - best) <= 1e-9 * max(1.0, abs(best))


@pytest.mark.parametrize(("solver", "why"), [
    ("ex-zero-discount", "assumes one successor per action"),
    ("ex-nonzero-discount", "assumes one successor per action"),
    ("dqn-greedy", "assumes one successor per action"),
    ("ccs", "keeps each point's path, not a policy"),
])
def test_solvers_that_assume_one_successor_refuse_saying_why(client, stochastic, solver,
                                                             why) -> None:
    env, _, weights, ids = stochastic
    response = client.http.post("/compose", json={
        "env": env, "terms": terms(ids, weights), "solver": solver})
    assert_problem(response, 422)
    body = response.json()
    assert body["limit"] == "stochastic" and "stochastic model" in body["detail"]
    assert why in body["detail"] and "'exact'" in body["detail"]


def test_scratch_trains_on_p_hat_without_a_built_in_env(client, stochastic) -> None:
    """An env registered by hand has no model of its own: scratch trains in P̂, its greedy
    policy scored there (never above exact's), and the same seed trains it again."""
    env, problem, weights, ids = stochastic
    best = reference(problem, weights, 1.0, 8).value
    request = {"env": env, "terms": terms(ids, weights), "solver": "scratch", "seed": 3}
    response = client.http.post("/compose", json=request)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["solver"] == "scratch" and body["policy"]
    assert body["stats"]["solver_stats"]["simulator"] == "stored-graph"
    assert "scored on P̂" in body["guarantee"]
    assert body["expected_return"] <= best + 1e-9 * max(1.0, abs(best))
    p, _ = kept_model(problem)
    policy = {(r["state"], k): r["action"] for r in body["policy"] if r["steps_left"] is None
              for k in range(1, 9)}
    policy |= {(r["state"], r["steps_left"]): r["action"] for r in body["policy"]
               if r["steps_left"] is not None}
    plain = evaluate(problem, policy, weights, 1.0, 8, p)
    assert abs(body["expected_return"] - plain) <= 1e-9 * max(1.0, abs(plain))
    again = client.http.post("/compose", json=request).json()
    assert again["policy"] == body["policy"]


def test_scratch_trains_in_a_slip_grids_own_model(client, new_name) -> None:
    """A grid with slip: scratch's episodes draw each outcome from the env's P, and its
    policy, scored on the env's true model (``dynamics: "true"``), is within exact's."""
    from app.envs.kinds.grid.model import make_grid, slippery
    from app.rl import expected

    env = new_name("slipscratch")
    response = client.http.post("/envs", json={
        "name": env, "kind": "grid", "params": {"size": 4, "moves": 4, "slip": 0.2}})
    assert response.status_code == 201, response.text
    model = client.http.post(f"/envs/{env}/models", json={
        "task": "path", "algorithm": "q-learning", "gamma": 0.99, "alpha": 0.1,
        "episodes": 2000}).json()["id"]  # scratch trains with its sources' hyperparameters
    client.seal(model)
    request = {"env": env, "terms": [{"model": model, "weight": 1.0}], "dynamics": "true",
               "horizon": 30, "solver": "scratch", "seed": 1}
    response = client.http.post("/compose", json=request)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["stats"]["solver_stats"]["simulator"] == "env"
    mdp = slippery(make_grid(4, moves=4), 0.2)
    reward = mdp.rewards["path"]
    best = float(expected.optimal(mdp, reward, horizon=30).values[30, mdp.start])
    value = expected.policy_value(mdp, reward, expected.policy_table(
        body["policy"], mdp.n_states, 30), 30)
    assert abs(body["expected_return"] - value) <= 1e-9 * max(1.0, abs(value))
    assert best - 0.1 * abs(best) < value <= best + 1e-9


def test_a_batch_answers_each_vector_as_alone(client, stochastic) -> None:
    env, _, _, ids = stochastic
    vectors = [[1.0, 0.0], [0.5, -0.5], [-1.0, 2.0]]
    response = client.http.post("/compose", json={
        "env": env, "terms": [{"model": m} for m in ids], "weights": vectors, "seed": 2})
    assert response.status_code == 200, response.text
    for row, result in zip(vectors, response.json()["results"], strict=True):
        one = client.http.post("/compose", json={
            "env": env, "terms": terms(ids, row), "seed": 2}).json()
        assert result["expected_return"] == one["expected_return"]
        assert result["policy"] == one["policy"] and result["path"] == one["path"]


def test_fronts_convex_and_pareto_over_expected_returns(client, stochastic) -> None:
    env, problem, _, ids = stochastic
    response = client.http.post("/front", json={
        "env": env, "terms": [{"model": m} for m in ids], "kind": "convex"})
    assert response.status_code == 200, response.text
    points = response.json()["points"]
    assert points
    for point in points:  # each CCS point is the optimum of its weight
        w = point["weight"]
        ref = reference(problem, w, 1.0, 8)
        assert abs(sum(a * b for a, b in zip(w, point["returns"], strict=True)) - ref.value) \
            <= 1e-9 * max(1.0, abs(ref.value))
        assert point["policy"] and point["path"][0]["state"] == problem.start
    response = client.http.post("/front", json={
        "env": env, "terms": [{"model": m} for m in ids], "kind": "pareto"})
    assert response.status_code == 200, response.text
    front = response.json()
    want = pareto_reference(problem, 1.0, 8)
    got = sorted(tuple(p["returns"]) for p in front["points"])
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert all(abs(a - b) <= 1e-9 * max(1.0, abs(b)) for a, b in zip(g, w, strict=True))
    assert all(p["policy"] for p in front["points"])
    assert "deterministic stationary policies" in front["guarantee"]
    assert "not the front over every policy" in front["guarantee"]


def pareto_reference(problem: Problem, gamma: float, horizon: int) -> list[tuple[float, ...]]:
    """Every deterministic stationary policy evaluated plainly, the non-dominated vectors."""
    p, _ = kept_model(problem)
    m = len(problem.counts)
    states = [s for s in problem.states if s not in problem.goals
              and any((s, a) in p for a in range(problem.n_actions))]
    options = [[a for a in range(problem.n_actions) if (s, a) in p] for s in states]
    vectors = set()
    for pick in itertools.product(*options):
        policy = {(s, k): a for s, a in zip(states, pick, strict=True)
                  for k in range(1, horizon + 1)}
        v = tuple(evaluate(problem, policy, [float(i == j) for j in range(m)], gamma, horizon,
                           p) for i in range(m))
        if all(x > -math.inf for x in v):
            vectors.add(v)
    def dominated(v, w):
        return all(b >= a - 1e-9 * max(1.0, abs(a)) for a, b in zip(v, w, strict=True)) and \
            any(b > a + 1e-9 * max(1.0, abs(a)) for a, b in zip(v, w, strict=True))
    front = [v for v in vectors if not any(dominated(v, w) for w in vectors)]
    unique: list[tuple[float, ...]] = []
    for v in sorted(front):
        if not unique or any(abs(a - b) > 1e-9 * max(1.0, abs(b))
                             for a, b in zip(v, unique[-1], strict=True)):
            unique.append(v)
    return unique


def test_a_stochastic_model_without_rewards_is_refused(client, new_name) -> None:
    problem = Problem(1, (0, 1, 2), ({(0, 0): {1: 2, 2: 1}},), ({},), 0, (2,))
    env = new_name("slipq")
    register(client, env, problem, horizon=4)
    model = client.http.post(f"/envs/{env}/models", json={
        "task": "t", "algorithm": "external", "gamma": 0.9}).json()["id"]
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 1.0, "visits": 2},
                   {"src": 0, "action": 0, "dst": 2, "q": 1.0, "visits": 1}])
    assert post_edges(client.http, model, body).status_code == 200
    client.seal(model)
    response = client.http.post("/compose", json={"env": env, "terms": [{"model": model}]})
    assert_problem(response, 422)
    assert response.json()["model"] == model and "stores no reward" in response.json()["detail"]


def slip_grid_terms(client, env: str, params: dict, tasks: tuple[str, ...]) -> list[int]:
    """A built-in stochastic grid env and a sealed model of each task with nothing recorded:
    terms that name the env's own rewards, for a compose on its true dynamics."""
    response = client.http.post("/envs", json={"name": env, "kind": "grid", "params": params})
    assert response.status_code == 201, response.text
    assert response.json()["dynamics"] == "stochastic"
    ids = []
    for task in tasks:
        model = client.http.post(f"/envs/{env}/models", json={
            "task": task, "algorithm": "external", "gamma": 1.0}).json()["id"]
        client.seal(model)
        ids.append(model)
    return ids


def test_compose_on_the_envs_true_dynamics(client, new_name) -> None:
    from app.envs.kinds.grid.model import make_grid, slippery
    from app.rl import expected

    env = new_name("slipgrid")
    ids = slip_grid_terms(client, env, {"size": 4, "moves": 4, "slip": 0.2}, ("path", "gold"))
    mdp = slippery(make_grid(4, moves=4), 0.2)
    reward = mdp.rewards["path"] + 0.5 * mdp.rewards["gold"]
    for gamma in (1.0, 0.9):
        best = float(expected.optimal(mdp, reward, horizon=30, gamma=gamma).values[30,
                                                                                   mdp.start])
        response = client.http.post("/compose", json={
            "env": env, "terms": terms(ids, [1.0, 0.5]), "dynamics": "true", "horizon": 30,
            "gamma": gamma})
        assert response.status_code == 200, response.text
        body = response.json()
        assert abs(body["expected_return"] - best) <= 1e-9 * max(1.0, abs(best))
        assert body["guarantee"].endswith(TRUE_MODEL_NOTE)
        assert "recorded" not in body["guarantee"] and "least-visited" not in body["guarantee"]
        table = expected.policy_table(body["policy"], mdp.n_states, 30)
        assert abs(expected.policy_value(mdp, reward, table, 30, gamma) - best) <= 1e-9 * max(
            1.0, abs(best))
    # recorded: the models stored nothing, so there is nothing to compose on
    response = client.http.post("/compose", json={"env": env, "terms": terms(ids, [1.0, 0.5])})
    assert_problem(response, 422)
    bad = client.http.post(f"/envs/{env}/models", json={
        "task": "treasure", "algorithm": "external", "gamma": 1.0}).json()["id"]
    client.seal(bad)
    response = client.http.post("/compose", json={
        "env": env, "terms": terms([bad], [1.0]), "dynamics": "true"})
    assert_problem(response, 422)
    assert response.json()["field"] == "terms.0" and "no reward 'treasure'" in response.json()[
        "detail"]


def test_true_dynamics_need_an_env_the_server_builds(client, stochastic) -> None:
    env, _, weights, ids = stochastic
    response = client.http.post("/compose", json={
        "env": env, "terms": terms(ids, weights), "dynamics": "true"})
    assert_problem(response, 422)
    assert response.json()["field"] == "dynamics"


def separately_recorded() -> Problem:
    """Two tasks' models of one slip, recorded apart: at (0, 0) the first saw the slip to 2,
    the second never did. The estimated model pools the counts, P̂(·|0, 0) = {1: 5/6, 2: 1/6},
    and gives each task its own mean reward there: 0.75 for the first, 2.0 for the second."""
    counts = ({(0, 0): {1: 3, 2: 1}, (0, 1): {3: 5}, (1, 0): {3: 2}, (2, 0): {3: 2}},
              {(0, 0): {1: 2}, (0, 1): {3: 4}, (1, 0): {3: 1}, (2, 0): {3: 3}})
    rewards = ({(0, 0, 1): 1.0, (0, 0, 2): 0.0, (0, 1, 3): 0.5, (1, 0, 3): 1.0, (2, 0, 3): 0.0},
               {(0, 0, 1): 2.0, (0, 1, 3): 0.5, (1, 0, 3): 0.0, (2, 0, 3): 1.0})
    return Problem(2, (0, 1, 2, 3), counts, rewards, 0, (3,))


def test_terms_that_saw_different_successors_compose_on_the_estimated_model(
        client, new_name) -> None:
    problem = separately_recorded()
    assert set(problem.counts[0][0, 0]) != set(problem.counts[1][0, 0])
    env = new_name("slip")
    register(client, env, problem, horizon=3)
    ids = post_terms(client, env, problem)
    response = client.http.post("/compose", json={
        "env": env, "terms": terms(ids, [1.0, 1.0]), "gamma": 1.0, "seed": 1})
    assert response.status_code == 200, response.text
    body = response.json()
    ref = reference(problem, [1.0, 1.0], 1.0, 3)
    # by hand: Q(0, 0) = 0.75 + 2.0 + (5/6 · (1 + 0) + 1/6 · (0 + 1)) = 3.75 > Q(0, 1) = 1.0
    assert ref.value == pytest.approx(3.75) and ref.policy[0, 3] == 0
    assert body["expected_return"] == pytest.approx(ref.value, rel=1e-12)
    assert body["expected_returns"] == pytest.approx([0.75 + 5 / 6, 2.0 + 1 / 6], rel=1e-12)
    assert body["expected_returns"] == pytest.approx(ref.term_values, rel=1e-12)
    assert body["stats"]["conflicts"] == 0 and body["min_visits"] == 3  # n(1, 0) = 2 + 1
    assert [r["action"] for r in body["policy"] if r["state"] == 0] == [0]


def stationary_front(mdp, names: tuple[str, ...], horizon: int) -> list[tuple[float, ...]]:
    """Every deterministic stationary policy of ``mdp`` evaluated plainly on its own ``P``,
    the non-dominated return vectors, sorted."""
    from app.rl import expected

    choosers = [s for s in range(mdp.n_states) if s not in set(mdp.goals.tolist())
                and mdp.valid[s].any()]
    vectors = set()
    for pick in itertools.product(*(np.flatnonzero(mdp.valid[s]) for s in choosers)):
        table = np.full(mdp.n_states, -1, dtype=np.int64)
        table[choosers] = pick
        vectors.add(tuple(expected.policy_value(mdp, mdp.rewards[n], table, horizon, 1.0)
                          for n in names))
    tol = 1e-9
    front = {v for v in vectors if not any(
        all(b >= a - tol for a, b in zip(v, w, strict=True))
        and any(b > a + tol for a, b in zip(v, w, strict=True)) for w in vectors)}
    return sorted(front)


def test_fronts_on_the_envs_true_dynamics(client, new_name) -> None:
    from app.envs.kinds.grid.model import make_grid, slippery
    from app.rl import expected

    params = {"size": 4, "moves": 2, "slip": 0.2, "hazard_seed": 3, "hazard_density": 0.3}
    env = new_name("slipfront")
    ids = slip_grid_terms(client, env, params, ("gold", "hazard"))
    mdp = slippery(make_grid(4, moves=2, hazard_seed=3, hazard_density=0.3), 0.2)
    objectives = [{"model": m} for m in ids]
    body = {"env": env, "terms": objectives, "horizon": 12, "dynamics": "true"}

    response = client.http.post("/front", json={**body, "kind": "pareto"})
    assert response.status_code == 200, response.text
    front = response.json()
    want = stationary_front(mdp, ("gold", "hazard"), 12)
    assert len(want) == 4  # a front with a trade-off, not one point
    got = sorted(tuple(p["returns"]) for p in front["points"])
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g == pytest.approx(w, rel=1e-9, abs=1e-9)
    assert "dynamics: true" in front["guarantee"]
    for point in front["points"]:  # each point's policy is worth its returns on the true P
        table = expected.policy_table(point["policy"], mdp.n_states, 12)
        for name, value in zip(("gold", "hazard"), point["returns"], strict=True):
            assert expected.policy_value(mdp, mdp.rewards[name], table, 12, 1.0) == \
                pytest.approx(value, rel=1e-9, abs=1e-9)

    response = client.http.post("/front", json={**body, "kind": "convex"})
    assert response.status_code == 200, response.text
    points = response.json()["points"]
    assert points and "dynamics: true" in response.json()["guarantee"]
    for point in points:  # each CCS point is the true optimum of its weight
        w = point["weight"]
        reward = w[0] * mdp.rewards["gold"] + w[1] * mdp.rewards["hazard"]
        best = expected.optimal(mdp, reward, horizon=12, gamma=1.0).value
        assert sum(a * b for a, b in zip(w, point["returns"], strict=True)) == pytest.approx(
            best, rel=1e-9, abs=1e-9)

    # recorded: the models stored nothing, so there is nothing to compute a front on
    assert_problem(client.http.post("/front", json={**body, "kind": "convex",
                                                    "dynamics": "recorded"}), 422)
    bad = client.http.post(f"/envs/{env}/models", json={
        "task": "treasure", "algorithm": "external", "gamma": 1.0}).json()["id"]
    client.seal(bad)
    response = client.http.post("/front", json={
        **body, "kind": "pareto", "terms": [*objectives[:1], {"model": bad}]})
    problem = assert_problem(response, 422, field="terms.1")
    assert "no reward 'treasure'" in problem["detail"]


def test_front_true_dynamics_need_an_env_the_server_builds(client, stochastic) -> None:
    env, _, _, ids = stochastic
    response = client.http.post("/front", json={
        "env": env, "terms": [{"model": m} for m in ids], "kind": "convex", "dynamics": "true"})
    assert_problem(response, 422, field="dynamics")
    response = client.http.post("/front", json={
        "env": env, "terms": [{"model": m} for m in ids], "kind": "convex",
        "dynamics": "estimated"})
    assert_problem(response, 422)
