"""``POST /compose`` with the exact solver, on tiny envs whose optimum is known by construction."""

from __future__ import annotations

import itertools
import math

import pytest

from tests.helpers import assert_problem, ndjson, post_edges, query, stored_counts

# A DAG: states 0..6, goal 6, two actions. Edges (src, action, dst, reward of a, reward of b).
# Paths from 0 to the goal, with their returns (a, b):
#   P1 0-1-6      (7, -1)      P2 0-1-3-4-6  (7, 1)
#   P3 0-2-6      (0,  5)      P4 0-2-3-4-6  (2, 5)
DAG = [
    (0, 0, 1, 5.0, -1.0),
    (0, 1, 2, 0.0, 2.0),
    (1, 0, 6, 2.0, 0.0),
    (1, 1, 3, 0.0, 0.0),
    (2, 0, 6, 0.0, 3.0),
    (2, 1, 3, 0.0, 1.0),
    (3, 0, 4, 1.0, 1.0),
    (4, 0, 6, 1.0, 1.0),
]
EXTRA_A = [(3, 1, 5, 100.0), (5, 0, 6, 100.0)]
"""Edges only model a recorded: a detour worth 200 to a, left out of any compose with b."""

P1 = [(0, 0, 1), (1, 0, 6)]
P2 = [(0, 0, 1), (1, 1, 3), (3, 0, 4), (4, 0, 6)]
P3 = [(0, 1, 2), (2, 0, 6)]

# A cycle 0 <-> 1 (reward 1 for a, -0.4 for b each way) with exits from both to the goal 3.
CYCLE = [(0, 0, 1, 1.0, -0.4), (1, 0, 0, 1.0, -0.4), (0, 1, 3, 0.0, 0.0), (1, 1, 3, 0.0, 0.0)]


def post(client, env_name, n_states, edges, task, gamma=0.9, seal=True):
    response = client.http.post(f"/envs/{env_name}/models",
                                json={"task": task, "algorithm": "external", "gamma": gamma})
    assert response.status_code == 201, response.text
    model = response.json()["id"]
    body = ndjson({"src": s, "action": a, "dst": d, "q": 0.0, "reward": r, "visits": 1}
                  for s, a, d, r in edges)
    assert post_edges(client.http, model, body).status_code == 200
    if seal:
        client.seal(model)
    return model


def register(client, env_name, n_states, goals, horizon=20):
    response = client.http.post("/envs", json={"name": env_name, "n_states": n_states,
                                               "n_actions": 2, "goals": goals,
                                               "horizon": horizon})
    assert response.status_code == 201, response.text


@pytest.fixture
def dag(client, new_name):
    """The DAG env and its models a (with the extra detour) and b."""
    env = new_name("dag")
    register(client, env, 7, [6])
    a = post(client, env, 7, [(s, x, d, ra) for s, x, d, ra, _ in DAG] + EXTRA_A, "a")
    b = post(client, env, 7, [(s, x, d, rb) for s, x, d, _, rb in DAG], "b")
    return env, a, b


@pytest.fixture
def cycle(client, new_name):
    env = new_name("cycle")
    register(client, env, 4, [3], horizon=5)
    a = post(client, env, 4, [(s, x, d, ra) for s, x, d, ra, _ in CYCLE], "a")
    b = post(client, env, 4, [(s, x, d, rb) for s, x, d, _, rb in CYCLE], "b")
    return env, a, b


def compose(client, **body):
    response = client.http.post("/compose", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def steps(result):
    return [(p["state"], p["action"], p["next_state"]) for p in result["path"]]


def brute_force(edges, weights, start, goals, horizon, gamma):
    """Best return over every path of at most ``horizon`` steps to a goal (tiny graphs)."""
    out = {}
    for s, _a, d, *rewards in edges:
        out.setdefault(s, []).append((d, sum(w * r for w, r in zip(weights, rewards,
                                                                    strict=True))))
    best = -math.inf
    frontier = [(start, 0.0, 0)]
    while frontier:
        s, ret, t = frontier.pop()
        if s in goals:
            best = max(best, ret)
            continue
        if t == horizon:
            continue
        for d, r in out.get(s, []):
            frontier.append((d, ret + gamma**t * r, t + 1))
    return best


@pytest.mark.parametrize(
    ("weights", "gamma", "horizon", "path", "ret", "term_returns"),
    [
        ((1.0, 1.0), 1.0, None, P2, 8.0, (7.0, 1.0)),
        ((1.0, -2.0), 1.0, None, P1, 9.0, (7.0, -1.0)),
        ((-1.0, 1.0), 1.0, None, P3, 5.0, (0.0, 5.0)),
        ((-1.0, -1.0), 1.0, None, P3, -5.0, (0.0, 5.0)),  # must still end at the goal
        ((1.0, 1.0), 0.5, None, P1, 5.0, (5.0 + 0.5 * 2.0, -1.0)),  # discounting flips it
        ((1.0, 1.0), 1.0, 3, P1, 6.0, (7.0, -1.0)),  # the horizon binds: P2 has 4 steps
        ((1.0, 1.0), 1.0, 2, P1, 6.0, (7.0, -1.0)),
        ((2.5, 0.0), 1.0, None, P1, 17.5, (7.0, -1.0)),  # P2 ties at a: the shorter path
    ],
)
def test_compose_dag(client, dag, weights, gamma, horizon, path, ret, term_returns):
    env, a, b = dag
    body = {"env": env, "terms": [{"model": a, "weight": weights[0]},
                                  {"model": b, "weight": weights[1]}], "gamma": gamma}
    if horizon is not None:
        body["horizon"] = horizon
    result = compose(client, **body)
    assert steps(result) == path
    assert result["return"] == pytest.approx(ret)
    edges = [(s, x, d, ra, rb) for s, x, d, ra, rb in DAG]
    h = 20 if horizon is None else horizon
    assert result["return"] == pytest.approx(brute_force(edges, weights, 0, {6}, h, gamma))
    assert [t["return"] for t in result["term_returns"]] == pytest.approx(term_returns)
    assert [(t["model"], t["task"], t["weight"]) for t in result["term_returns"]] == [
        (a, "a", weights[0]), (b, "b", weights[1])]
    assert result["reached_goal"] is True
    assert result["solver"] == "exact"
    assert result["env"] == env and result["start"] == 0
    assert result["gamma"] == gamma and result["horizon"] == h
    # each step's reward is the composed, undiscounted reward of its edge
    reward = {(s, x): weights[0] * ra + weights[1] * rb for s, x, _, ra, rb in DAG}
    assert [p["reward"] for p in result["path"]] == pytest.approx(
        [reward[(s, x)] for s, x, _ in path])
    assert sum(gamma**t * p["reward"] for t, p in enumerate(result["path"])) == pytest.approx(
        result["return"])


def test_compose_response_fields_and_stats(client, dag):
    env, a, b = dag
    result = compose(client, env=env, terms=[{"model": a, "weight": 1}, {"model": b}])
    assert set(result) >= {"path", "return", "term_returns", "reached_goal", "solver",
                           "guarantee", "stats"}
    assert set(result["path"][0]) >= {"state", "action", "next_state", "reward"}
    assert result["path"][0]["action_name"] is None
    assert "optimal" in result["guarantee"]
    assert "recovered" not in result["guarantee"]  # rewards were stored
    stats = result["stats"]
    assert stats["edges"] == len(DAG)
    assert stats["edges_per_term"] == [len(DAG) + len(EXTRA_A), len(DAG)]
    assert stats["left_out"] == len(EXTRA_A)
    assert stats["states"] == 6  # 0..4 and 6: state 5 only lies on a's detour
    assert stats["conflicts"] == 0 and stats["unreachable"] == 0
    assert stats["rewards_recovered"] == [False, False]
    assert stats["is_dag"] is True
    assert stats["method"]
    for key in ("load_ms", "solve_ms", "total_ms"):
        assert stats[key] >= 0
    assert stats["total_ms"] >= stats["solve_ms"]


def test_single_term_uses_all_its_edges(client, dag):
    env, a, _ = dag
    result = compose(client, env=env, terms=[{"model": a, "weight": 1.0}])
    assert steps(result) == [(0, 0, 1), (1, 1, 3), (3, 1, 5), (5, 0, 6)]
    assert result["return"] == 205.0
    assert result["stats"]["left_out"] == 0
    assert result["stats"]["edges"] == len(DAG) + len(EXTRA_A)


def test_compose_from_another_start(client, dag):
    env, a, b = dag
    result = compose(client, env=env, terms=[{"model": a}, {"model": b}], start=2)
    assert steps(result) == [(2, 1, 3), (3, 0, 4), (4, 0, 6)]
    assert result["return"] == 5.0 and result["start"] == 2
    assert result["stats"]["states"] == 4  # 2, 3, 4, 6: only what start 2 reaches


def test_compose_start_at_a_goal_is_an_empty_path(client, dag):
    env, a, b = dag
    result = compose(client, env=env, terms=[{"model": a}, {"model": b}], start=6)
    assert result["path"] == [] and result["return"] == 0.0 and result["reached_goal"] is True


def test_compose_with_other_goals(client, dag):
    env, a, b = dag
    result = compose(client, env=env, terms=[{"model": a}, {"model": b}], goals=[3])
    assert steps(result) == [(0, 0, 1), (1, 1, 3)]  # 4 + 0 beats 2 + 1
    assert result["return"] == 4.0


def test_compose_action_names(client, new_name):
    env = new_name("named")
    response = client.http.post("/envs", json={"name": env, "n_states": 2, "n_actions": 2,
                                               "goals": [1], "action_names": ["stay", "go"]})
    assert response.status_code == 201
    model = post(client, env, 2, [(0, 1, 1, 1.0)], "a")
    result = compose(client, env=env, terms=[{"model": model}])
    assert result["path"] == [{"state": 0, "action": 1, "action_name": "go", "next_state": 1,
                               "reward": 1.0, "observation": None, "next_observation": None}]


@pytest.mark.parametrize(
    ("weights", "gamma", "horizon", "ret", "length"),
    [
        ((1.0, 0.0), 1.0, 5, 4.0, 5),  # round the cycle four times, then out
        ((1.0, 0.0), 1.0, 1, 0.0, 1),  # no room for the cycle
        ((1.0, 0.0), 0.5, 5, 1.875, 5),
        ((1.0, 1.0), 1.0, 5, 2.4, 5),  # 0.6 a step: still worth it
        ((1.0, 3.0), 1.0, 5, 0.0, 1),  # -0.2 a step: straight out
        ((-1.0, 0.0), 1.0, 5, 0.0, 1),
        ((1.0, 0.0), 1.0, 12, 11.0, 12),  # beyond the env's horizon when asked to
    ],
)
def test_compose_cyclic_graph(client, cycle, weights, gamma, horizon, ret, length):
    env, a, b = cycle
    result = compose(client, env=env, terms=[{"model": a, "weight": weights[0]},
                                             {"model": b, "weight": weights[1]}],
                     gamma=gamma, horizon=horizon)
    assert result["return"] == pytest.approx(ret)
    assert result["return"] == pytest.approx(
        brute_force(CYCLE, weights, 0, {3}, horizon, gamma))
    assert len(result["path"]) == length <= horizon
    assert result["path"][-1]["next_state"] == 3 and result["reached_goal"] is True
    assert result["stats"]["is_dag"] is False
    assert all(p["next_state"] == q["state"]
               for p, q in itertools.pairwise(result["path"]))


def test_compose_cycle_uses_env_horizon_by_default(client, cycle):
    env, a, _ = cycle
    result = compose(client, env=env, terms=[{"model": a}])
    assert result["horizon"] == 5 and result["return"] == 4.0


def test_rewards_recovered_from_q(client, new_name):
    """A bare Q-table (no rewards): r = Q(s,a) − γ max Q(s',·), and the response says so."""
    env = new_name("qtable")
    register(client, env, 3, [2])
    response = client.http.post(f"/envs/{env}/models",
                                json={"task": "q", "algorithm": "external", "gamma": 0.5})
    model = response.json()["id"]
    # r(0,0)=1, r(1,0)=4 (into the goal): Q(1,0)=4, Q(0,0)=1+0.5*4=3; Q(0,1)=0 straight out
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 3.0},
                   {"src": 1, "action": 0, "dst": 2, "q": 4.0},
                   {"src": 0, "action": 1, "dst": 2, "q": 0.0}])
    post_edges(client.http, model, body)
    client.seal(model)
    result = compose(client, env=env, terms=[{"model": model}])
    assert steps(result) == [(0, 0, 1), (1, 0, 2)]
    assert result["return"] == pytest.approx(5.0)
    assert result["stats"]["rewards_recovered"] == [True]
    assert "recovered" in result["guarantee"]


def test_cache_hit_on_repeat_and_miss_on_another_start(client, dag):
    env, a, b = dag
    body = {"env": env, "terms": [{"model": a}, {"model": b}]}
    first = compose(client, **body)
    second = compose(client, **body)
    assert first["stats"]["cache_hit"] is False
    assert second["stats"]["cache_hit"] is True
    assert second["path"] == first["path"] and second["return"] == first["return"]
    # other weights, gamma or horizon reuse the same graph
    assert compose(client, **body, gamma=0.5, horizon=3)["stats"]["cache_hit"] is True
    assert compose(client, **body, start=2)["stats"]["cache_hit"] is False
    assert compose(client, **body, start=2)["stats"]["cache_hit"] is True
    # the terms in another order are another graph
    swapped = compose(client, env=env, terms=[{"model": b}, {"model": a}])
    assert swapped["stats"]["cache_hit"] is False
    assert swapped["return"] == first["return"]


def test_the_seal_writes_the_snapshot_of_the_models_revision(client, server, dag):
    env, a, b = dag
    rows = query(server.database_url,
                 "SELECT s.model_id, s.n_edges, s.revision, m.revision FROM snapshots s"
                 " JOIN models m ON m.id = s.model_id WHERE s.model_id IN (?, ?)"
                 " ORDER BY s.model_id", (a, b))
    assert [(r[0], r[1]) for r in rows] == [(a, len(DAG) + len(EXTRA_A)), (b, len(DAG))]
    assert all(r[2] == r[3] for r in rows)
    assert compose(client, env=env, terms=[{"model": a}, {"model": b}])["return"] == 8.0


def test_new_version_is_a_new_graph(client, dag):
    env, a, b = dag
    compose(client, env=env, terms=[{"model": a}, {"model": b}])
    # a second version of task b that prefers the other branch
    b2 = post(client, env, 7, [(s, x, d, 10.0 * rb) for s, x, d, _, rb in DAG], "b")
    result = compose(client, env=env, terms=[{"model": a}, {"model": b2}])
    assert result["stats"]["cache_hit"] is False
    assert steps(result) == [(0, 1, 2), (2, 1, 3), (3, 0, 4), (4, 0, 6)]  # P4: 2 + 50
    assert result["return"] == 52.0


# -- bad input -------------------------------------------------------------------------------


def bad_compose(client, server, status, body, **fields):
    before = stored_counts(server.database_url)
    problem = assert_problem(client.http.post("/compose", json=body), status, **fields)
    assert stored_counts(server.database_url) == before
    return problem


def test_unknown_env_is_404(client, server, dag):
    _, a, _ = dag
    problem = bad_compose(client, server, 404, {"env": "no-such-env", "terms": [{"model": a}]},
                          env="no-such-env")
    assert "no-such-env" in problem["detail"]


def test_no_terms_is_422(client, server, dag):
    env, _, _ = dag
    problem = bad_compose(client, server, 422, {"env": env, "terms": []}, field="terms")
    assert "term" in problem["detail"]
    bad_compose(client, server, 422, {"env": env})


def test_unknown_model_is_404(client, server, dag):
    env, a, _ = dag
    problem = bad_compose(client, server, 404,
                          {"env": env, "terms": [{"model": a}, {"model": 987_654}]},
                          model=987_654)
    assert "987654" in problem["detail"]


def test_model_of_another_env_is_422(client, server, dag, cycle):
    env, a, _ = dag
    _, other, _ = cycle
    problem = bad_compose(client, server, 422, {"env": env, "terms": [{"model": a},
                                                                       {"model": other}]},
                          model=other)
    assert str(other) in problem["detail"] and env in problem["detail"]


def test_unsealed_model_is_409(client, server, dag):
    env, a, _ = dag
    training = post(client, env, 7, [(0, 0, 1, 1.0), (1, 0, 6, 1.0)], "c", seal=False)
    problem = bad_compose(client, server, 409, {"env": env, "terms": [{"model": a},
                                                                       {"model": training}]},
                          model=training)
    assert "seal" in problem["detail"]


@pytest.mark.parametrize(
    ("change", "field"),
    [({"start": 7}, "start"), ({"start": 100}, "start"), ({"goals": [6, 7]}, "goals")],
)
def test_start_or_goal_out_of_range_is_422(client, server, dag, change, field):
    env, a, b = dag
    problem = bad_compose(client, server, 422,
                          {"env": env, "terms": [{"model": a}, {"model": b}], **change},
                          field=field)
    assert "out of range" in problem["detail"]


@pytest.mark.parametrize(
    ("change", "field"),
    [({"start": -1}, "start"), ({"goals": [-1]}, "goals.0"), ({"horizon": -1}, "horizon"),
     ({"gamma": 1.5}, "gamma"), ({"gamma": -0.5}, "gamma"), ({"solver": "magic"}, "solver"),
     ({"k": 0}, "k"), ({"colour": 1}, "colour")],
)
def test_invalid_request_is_422(client, server, dag, change, field):
    env, a, b = dag
    problem = bad_compose(client, server, 422,
                          {"env": env, "terms": [{"model": a}, {"model": b}], **change})
    assert problem["errors"][0]["field"] == field


@pytest.mark.parametrize("token", [b"NaN", b"Infinity", b"-Infinity", b"1e400"])
def test_non_finite_weight_is_422(client, server, dag, token):
    env, a, _ = dag
    before = stored_counts(server.database_url)
    body = b'{"env": "%s", "terms": [{"model": %d, "weight": %s}]}' % (env.encode(), a, token)
    response = client.http.post("/compose", content=body,
                                headers={"Content-Type": "application/json"})
    problem = assert_problem(response, 422)
    assert problem["errors"][0]["field"] == "terms.0.weight"
    assert stored_counts(server.database_url) == before


def test_no_path_to_a_goal_is_422(client, server, dag):
    env, a, b = dag
    # goal 5 is reachable only over a's detour, which b never recorded
    problem = bad_compose(client, server, 422, {"env": env, "terms": [{"model": a},
                                                                       {"model": b}],
                                                "goals": [5]})
    assert "no path" in problem["detail"]
    assert compose(client, env=env, terms=[{"model": a}], goals=[5])["return"] == 105.0


def test_horizon_too_short_is_422(client, server, dag):
    env, a, b = dag
    for horizon in (0, 1):
        problem = bad_compose(client, server, 422, {"env": env, "terms": [{"model": a},
                                                                           {"model": b}],
                                                    "horizon": horizon})
        assert "no path" in problem["detail"] and f"at most {horizon} steps" in problem["detail"]


def test_env_without_goals_is_422(client, server, new_name):
    env = new_name("nogoal")
    register(client, env, 2, [])
    model = post(client, env, 2, [(0, 0, 1, 1.0)], "a")
    problem = bad_compose(client, server, 422, {"env": env, "terms": [{"model": model}]},
                          field="goals")
    assert "goal" in problem["detail"]
    assert compose(client, env=env, terms=[{"model": model}], goals=[1])["return"] == 1.0
