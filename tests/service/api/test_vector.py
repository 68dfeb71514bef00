"""Vector-reward models (k named components on one edge row), compose terms naming a
component, and models without q: on a live server, on SQLite and PostgreSQL."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from app.cli import main as cli
from tests.helpers import assert_problem, ndjson, post_edges, query, stored_counts

N_STATES, N_ACTIONS = 10, 3
NAMES = ["treasure", "time", "fuel"]


def register(client, name, n_states=N_STATES, n_actions=N_ACTIONS, goals=None, horizon=20):
    r = client.http.post("/envs", json={"name": name, "n_states": n_states,
                                        "n_actions": n_actions,
                                        "goals": [n_states - 1] if goals is None else goals,
                                        "horizon": horizon})
    assert r.status_code == 201, r.text


def create(client, env, task="explore", components=None, gamma=1.0):
    body = {"task": task, "algorithm": "external", "gamma": gamma}
    if components is not None:
        body["components"] = components
    r = client.http.post(f"/envs/{env}/models", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def stored_rows(server, model_id):
    """``(src, action, dst, q, reward, rewards as floats, visits)`` straight from the
    database, one row per ``(src, action)``."""
    rows = query(server.database_url, "SELECT src, action, dst, q, reward, rewards, visits"
                 " FROM edges WHERE model_id = ? ORDER BY src, action", (model_id,))
    out = []
    for s, a, d, q, r, packed, v in rows:
        vector = None if packed is None else list(struct.unpack(f"<{len(packed) // 8}d",
                                                                bytes(packed)))
        out.append((s, a, d, q, r, vector, v))
    return out


@pytest.fixture
def vector(client, new_name):
    env = new_name("vec")
    register(client, env)
    return env, create(client, env, components=NAMES)


GOOD = [
    {"src": 0, "action": 0, "dst": 1, "reward": [1.0, -1.0, 0.5], "visits": 3},
    {"src": 1, "action": 1, "dst": 2, "reward": [0, -1, 2]},
    {"src": 2, "action": 2, "dst": 9, "reward": [1e300, -2.5, 0.0], "visits": 7, "q": None},
]


# -- ingest and reads ------------------------------------------------------------------------


def test_vector_ingest_round_trip(client, server, vector):
    env, model = vector
    assert model["components"] == NAMES
    again = [{"src": 0, "action": 0, "dst": 1, "reward": [2.0, -2.0, 1.0], "visits": 4}]
    r = post_edges(client.http, model["id"], ndjson(GOOD + again))
    assert r.status_code == 200, r.text
    assert r.json() == {"model": model["id"], "accepted": 4}
    # one row per (src, action): dst and visits once, the k rewards in one value
    assert stored_rows(server, model["id"]) == [
        (0, 0, 1, None, None, [2.0, -2.0, 1.0], 4),
        (1, 1, 2, None, None, [0.0, -1.0, 2.0], 0),
        (2, 2, 9, None, None, [1e300, -2.5, 0.0], 7),
    ]
    got = client.get_model(model["id"])
    assert got["components"] == NAMES and got["n_edges"] == 3
    edges = client.http.get(f"/models/{model['id']}/edges").json()["items"]
    assert edges[0] == {"src": 0, "action": 0, "dst": 1, "q": None,
                        "reward": [2.0, -2.0, 1.0], "visits": 4}
    assert [e["reward"] for e in edges[1:]] == [[0.0, -1.0, 2.0], [1e300, -2.5, 0.0]]
    sub = client.http.get(f"/envs/{env}/subgraph", params={"depth": 5}).json()
    labels = {(e["src"], e["dst"]): e["labels"][0] for e in sub["edges"]}
    assert labels[(1, 2)]["reward"] == [0.0, -1.0, 2.0] and labels[(1, 2)]["q"] is None
    listed = client.http.get("/models", params={"env": env}).json()["items"]
    assert [m["components"] for m in listed] == [NAMES]


def test_cli_edges_shows_reward_vectors_and_missing_q(client, server, vector, capsys):
    _, model = vector
    post_edges(client.http, model["id"], ndjson(GOOD))
    cli(["edges", str(model["id"]), "--server", server.base_url])
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[2:]]
    assert rows[0] == ["0", "0", "1", "1,-1,0.5", "3"]  # q: an empty cell
    assert rows[2] == ["2", "2", "9", "1e+300,-2.5,0", "7"]


def test_a_scalar_model_shows_no_components_and_may_omit_q(client, server, new_name):
    env = new_name("qless")
    register(client, env)
    model = create(client, env, task="plain")
    assert model["components"] is None
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "reward": 2.0},
                   {"src": 1, "action": 0, "dst": 9, "q": 1.5, "reward": None}])
    assert post_edges(client.http, model["id"], body).status_code == 200
    assert stored_rows(server, model["id"]) == [(0, 0, 1, None, 2.0, None, 0),
                                                (1, 0, 9, 1.5, None, None, 0)]
    items = client.http.get(f"/models/{model['id']}/edges").json()["items"]
    assert [(e["q"], e["reward"]) for e in items] == [(None, 2.0), (1.5, None)]


OK = b'{"src":3,"action":1,"dst":4,"reward":[1.0,2.0,3.0]}'

BAD_VECTOR_LINES = {
    "too-short": (b'{"src":3,"action":1,"dst":4,"reward":[1.0,2.0]}', "has 2 values"),
    "too-long": (b'{"src":3,"action":1,"dst":4,"reward":[1,2,3,4]}', "has 4 values"),
    "empty": (b'{"src":3,"action":1,"dst":4,"reward":[]}', "has 0 values"),
    "nan": (b'{"src":3,"action":1,"dst":4,"reward":[1.0,NaN,3.0]}', "reward[1] ('time')"),
    "infinity": (b'{"src":3,"action":1,"dst":4,"reward":[Infinity,1,2]}', "reward[0]"),
    "minus-infinity": (b'{"src":3,"action":1,"dst":4,"reward":[1,2,-Infinity]}', "reward[2]"),
    "overflow": (b'{"src":3,"action":1,"dst":4,"reward":[1,2,1e400]}', "reward[2]"),
    "huge-int": (b'{"src":3,"action":1,"dst":4,"reward":[1,2,1%s]}' % (b"0" * 400),
                 "reward[2]"),
    "string": (b'{"src":3,"action":1,"dst":4,"reward":["1",2,3]}', "reward[0]"),
    "bool": (b'{"src":3,"action":1,"dst":4,"reward":[1,true,3]}', "reward[1]"),
    "null-inside": (b'{"src":3,"action":1,"dst":4,"reward":[1,null,3]}', "reward[1]"),
    "nested": (b'{"src":3,"action":1,"dst":4,"reward":[[1],2,3]}', "reward[0]"),
    "scalar": (b'{"src":3,"action":1,"dst":4,"reward":1.0}', "got a number"),
    "object": (b'{"src":3,"action":1,"dst":4,"reward":{"time":1}}', "list of 3"),
    "missing": (b'{"src":3,"action":1,"dst":4}', "missing reward"),
    "null": (b'{"src":3,"action":1,"dst":4,"reward":null}', "missing reward"),
    "with-q": (b'{"src":3,"action":1,"dst":4,"q":1.0,"reward":[1,2,3]}', "carry no q"),
}


@pytest.mark.parametrize(("bad", "says"), list(BAD_VECTOR_LINES.values()),
                         ids=list(BAD_VECTOR_LINES))
def test_bad_vector_line_is_422_naming_it_and_stores_nothing(client, server, vector, bad, says):
    _, model = vector
    post_edges(client.http, model["id"], ndjson(GOOD[:1]))  # something stored already
    before, rows = stored_counts(server.database_url), stored_rows(server, model["id"])
    revision = client.get_model(model["id"])["revision"]
    body = ndjson(GOOD) + bad + b"\n" + OK + b"\n"
    problem = assert_problem(post_edges(client.http, model["id"], body), 422, line=4)
    assert problem["detail"].startswith("line 4: ") and says in problem["detail"], problem
    assert problem["field"] == ("q" if says == "carry no q" else "reward")
    assert stored_counts(server.database_url) == before
    assert stored_rows(server, model["id"]) == rows
    assert client.get_model(model["id"])["revision"] == revision


def test_the_components_are_named_when_the_length_is_wrong(client, vector):
    _, model = vector
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "reward": [1.0]}])
    problem = assert_problem(post_edges(client.http, model["id"], body), 422, line=1)
    assert "3 components ('treasure', 'time', 'fuel')" in problem["detail"]


BAD_SCALAR_LINES = {
    "list-reward": (b'{"src":3,"action":1,"dst":4,"q":1.0,"reward":[1.0,2.0]}', "reward",
                    "reward is a list"),
    "neither": (b'{"src":3,"action":1,"dst":4,"visits":2}', "q", "neither"),
    "both-null": (b'{"src":3,"action":1,"dst":4,"q":null,"reward":null}', "q", "neither"),
}


@pytest.mark.parametrize(("bad", "field", "says"), list(BAD_SCALAR_LINES.values()),
                         ids=list(BAD_SCALAR_LINES))
def test_bad_scalar_line_is_422_naming_it_and_stores_nothing(client, server, new_name, bad,
                                                             field, says):
    env = new_name("scalar")
    register(client, env)
    model = create(client, env, task="t")
    good = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 1.0}, {"src": 1, "action": 0,
                                                                 "dst": 2, "reward": 1.0}])
    assert post_edges(client.http, model["id"], good).status_code == 200
    before, rows = stored_counts(server.database_url), stored_rows(server, model["id"])
    body = good + b'{"src":2,"action":0,"dst":3,"q":0.5}\n' + bad + b"\n"
    problem = assert_problem(post_edges(client.http, model["id"], body), 422, line=4,
                             field=field)
    assert says in problem["detail"]
    assert stored_counts(server.database_url) == before
    assert stored_rows(server, model["id"]) == rows


@pytest.mark.parametrize("components", [[], ["a", "a"], ["a b"], [1, 2], "ab",
                                        [f"c{i}" for i in range(65)]],
                         ids=["empty", "twice", "bad-name", "not-names", "not-a-list", "65"])
def test_bad_components_are_422_and_create_nothing(client, server, new_name, components):
    env = new_name("badc")
    register(client, env)
    before = stored_counts(server.database_url)
    r = client.http.post(f"/envs/{env}/models", json={"task": "t", "algorithm": "external",
                                                      "gamma": 1.0, "components": components})
    assert_problem(r, 422)
    assert stored_counts(server.database_url) == before


def test_a_qtable_upload_to_a_vector_model_is_422(client, server, vector):
    _, model = vector
    before = stored_counts(server.database_url)
    table = {"q": [[0.0] * N_ACTIONS] * N_STATES, "next_state": [[-1] * N_ACTIONS] * N_STATES}
    r = client.http.put(f"/models/{model['id']}/qtable", json=table)
    problem = assert_problem(r, 422, model=model["id"])
    assert "vector-reward model" in problem["detail"]
    assert stored_counts(server.database_url) == before


# -- compose ---------------------------------------------------------------------------------


def random_problem(rng, n, n_actions, k, dag):
    """A deterministic graph with a path 0 → n−1 (action 0 steps to s+1) and k rewards on
    every edge, multiples of 1/4 (sums are exact in any order)."""
    edges = {}
    for s in range(n - 1):
        edges[(s, 0)] = s + 1
        for a in range(1, n_actions):
            if rng.random() < 0.7:
                edges[(s, a)] = int(rng.integers(s + 1, n) if dag else rng.integers(0, n))
    keys = sorted(edges)
    rewards = rng.integers(-20, 21, size=(len(keys), k)) / 4.0
    return [(s, a, edges[(s, a)], rewards[i].tolist()) for i, (s, a) in enumerate(keys)]


def post_vector(client, env, edges, names, task="explore"):
    model = create(client, env, task=task, components=names)
    body = ndjson({"src": s, "action": a, "dst": d, "reward": r, "visits": 1}
                  for s, a, d, r in edges)
    assert post_edges(client.http, model["id"], body).status_code == 200
    client.seal(model["id"])
    return model["id"]


def post_scalar(client, env, edges, i, task, q=True):
    model = create(client, env, task=task)
    body = ndjson({"src": s, "action": a, "dst": d, "reward": r[i], "visits": 1,
                   **({"q": 0.0} if q else {})} for s, a, d, r in edges)
    assert post_edges(client.http, model["id"], body).status_code == 200
    client.seal(model["id"])
    return model["id"]


def compose(client, **body):
    r = client.http.post("/compose", json=body)
    assert r.status_code == 200, r.text
    return r.json()


WEIGHTS = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0, 1.0), (0.7, -0.3, 0.0),
           (-1.0, 2.0, -0.5), (0.25, 0.25, 0.5)]


@pytest.mark.parametrize("dag", [True, False], ids=["dag", "cycles"])
def test_compose_over_components_equals_compose_over_scalar_models(client, new_name, dag):
    rng = np.random.default_rng(7 if dag else 8)
    for trial in range(3):
        env = new_name("eq")
        n = 9
        register(client, env, n_states=n, n_actions=3, horizon=12)
        edges = random_problem(rng, n, 3, len(NAMES), dag)
        vec = post_vector(client, env, edges, NAMES)
        scalars = [post_scalar(client, env, edges, i, f"s{i}") for i in range(len(NAMES))]
        for weights in WEIGHTS:
            by_component = compose(client, env=env, terms=[
                {"model": vec, "component": c, "weight": w}
                for c, w in zip(NAMES, weights, strict=True)])
            by_model = compose(client, env=env, terms=[
                {"model": m, "weight": w} for m, w in zip(scalars, weights, strict=True)])
            assert by_component["path"] == by_model["path"], (trial, weights)
            assert by_component["return"] == by_model["return"]
            assert [t["return"] for t in by_component["term_returns"]] == \
                [t["return"] for t in by_model["term_returns"]]
            assert [t["component"] for t in by_component["term_returns"]] == NAMES
            assert [t["component"] for t in by_model["term_returns"]] == [None] * 3
            assert by_component["stats"]["edges"] == by_model["stats"]["edges"] == len(edges)


def test_components_mix_with_scalar_models_and_aliases(client, new_name):
    rng = np.random.default_rng(3)
    env = new_name("mix")
    register(client, env, n_states=8, n_actions=2, horizon=10)
    edges = random_problem(rng, 8, 2, 2, True)
    vec = post_vector(client, env, edges, ["treasure", "time"])
    scalar = post_scalar(client, env, edges, 1, "time-alone")
    mixed = compose(client, env=env, terms=[
        {"model": "explore@latest", "component": "treasure", "weight": 1.0},
        {"model": scalar, "weight": -0.5}])
    same = compose(client, env=env, terms=[
        {"model": vec, "component": "treasure", "weight": 1.0},
        {"model": vec, "component": "time", "weight": -0.5}])
    assert mixed["path"] == same["path"] and mixed["return"] == same["return"]
    assert [(t["model"], t["component"], t["ref"]) for t in mixed["term_returns"]] == [
        (vec, "treasure", "explore@latest"), (scalar, None, None)]
    assert same["stats"]["edges_per_term"] == [len(edges), len(edges)]


def test_cli_compose_names_components(client, server, new_name, capsys):
    rng = np.random.default_rng(5)
    env = new_name("clic")
    register(client, env, n_states=8, n_actions=2, horizon=10)
    vec = post_vector(client, env, random_problem(rng, 8, 2, 2, True), ["treasure", "time"])
    want = compose(client, env=env, terms=[
        {"model": vec, "component": "treasure", "weight": 1.0},
        {"model": vec, "component": "time", "weight": -0.5}])
    cli(["compose", "--server", server.base_url, "--env", env, "--json",
         "--term", "explore@latest/treasure", "--term", f"{vec}/time:-0.5"])
    got = json.loads(capsys.readouterr().out)
    assert got["path"] == want["path"] and got["return"] == want["return"]
    assert [t["component"] for t in got["term_returns"]] == ["treasure", "time"]
    cli(["compose", "--server", server.base_url, "--env", env,
         "--term", "explore@latest/treasure", "--term", f"{vec}/time:-0.5"])
    assert "explore@latest/treasure (model" in capsys.readouterr().out  # the summary's term label
    cli(["front", "--server", server.base_url, "--env", env,
         "--term", "explore@latest/treasure", "--term", f"{vec}/time"])
    header = capsys.readouterr().out.splitlines()[0]
    assert "explore@latest/treasure" in header and "explore (" in header and "/time" in header


def test_bad_component_terms_are_422(client, vector, new_name):
    env, model = vector
    post_edges(client.http, model["id"], ndjson(GOOD))
    client.seal(model["id"])
    scalar = create(client, env, task="plain")
    post_edges(client.http, scalar["id"], ndjson([{"src": 0, "action": 0, "dst": 9,
                                                   "reward": 1.0}]))
    client.seal(scalar["id"])
    r = client.http.post("/compose", json={"env": env, "terms": [
        {"model": model["id"], "component": "gold"}]})
    problem = assert_problem(r, 422, field="terms.0.component", component="gold",
                             model=model["id"])
    assert "'gold'" in problem["detail"] and "'treasure', 'time', 'fuel'" in problem["detail"]
    r = client.http.post("/compose", json={"env": env, "terms": [
        {"model": scalar["id"], "weight": 1.0}, {"model": model["id"]}]})
    problem = assert_problem(r, 422, field="terms.1.component", components=NAMES, term=1)
    assert "'treasure', 'time', 'fuel'" in problem["detail"]
    r = client.http.post("/compose", json={"env": env, "terms": [
        {"model": scalar["id"], "component": "time"}]})
    problem = assert_problem(r, 422, field="terms.0.component", model=scalar["id"])
    assert "no components" in problem["detail"]


# -- models without q ------------------------------------------------------------------------

Q_READERS = ["ex-zero-discount", "greedy-k", "transfer", "gpi", "dqn-greedy"]


def test_q_less_models_compose_with_reward_solvers_and_are_refused_by_q_readers(client,
                                                                             new_name):
    rng = np.random.default_rng(11)
    env = new_name("noq")
    register(client, env, n_states=8, n_actions=2, horizon=10)
    edges = random_problem(rng, 8, 2, 2, True)
    with_q = [post_scalar(client, env, edges, i, f"q{i}") for i in range(2)]
    without = [post_scalar(client, env, edges, i, f"r{i}", q=False) for i in range(2)]
    vec = post_vector(client, env, edges, ["a", "b"])
    weights = (1.0, -0.75)
    want = compose(client, env=env, terms=[{"model": m, "weight": w}
                                           for m, w in zip(with_q, weights, strict=True)])
    for solver in ("exact", "ex-nonzero-discount", "scratch"):
        got = compose(client, env=env, solver=solver, terms=[
            {"model": m, "weight": w} for m, w in zip(without, weights, strict=True)])
        if solver != "scratch":
            assert got["path"] == want["path"] and got["return"] == want["return"], solver
    for solver in Q_READERS:
        # a q-less model in the second term: the problem names it
        r = client.http.post("/compose", json={"env": env, "solver": solver, "terms": [
            {"model": with_q[0], "weight": 1.0}, {"model": without[1], "weight": 1.0}]})
        problem = assert_problem(r, 422, model=without[1], term=1)
        assert f"model {without[1]} stores no q" in problem["detail"], problem
        r = client.http.post("/compose", json={"env": env, "solver": solver, "terms": [
            {"model": vec, "component": "a"}]})
        assert_problem(r, 422, model=vec, term=0)
        # with q everywhere the same solver runs
        r = client.http.post("/compose", json={"env": env, "solver": solver, "terms": [
            {"model": m, "weight": 1.0} for m in with_q]})
        assert r.status_code == 200, (solver, r.text)


def test_recovering_rewards_needs_q_on_every_edge(client, new_name):
    """An edge without reward gets it from the Bellman residual, which reads the successors'
    q: a model storing q on some edges and only rewards on others cannot be recovered."""
    env = new_name("mixq")
    register(client, env, n_states=4, n_actions=1)
    model = create(client, env, task="half")
    body = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 3.0},
                   {"src": 1, "action": 0, "dst": 2, "reward": 1.0},
                   {"src": 2, "action": 0, "dst": 3, "q": 1.0, "reward": 1.0}])
    assert post_edges(client.http, model["id"], body).status_code == 200
    client.seal(model["id"])
    r = client.http.post("/compose", json={"env": env, "terms": [{"model": model["id"]}]})
    problem = assert_problem(r, 422, model=model["id"])
    assert "no q on 1 edges" in problem["detail"] and "no reward on 1 edges" in problem["detail"]


def test_the_stored_rewards_are_k_float64_in_order(client, server, vector):
    """The storage format other readers (snapshots, exports) rely on."""
    _, model = vector
    post_edges(client.http, model["id"], ndjson(GOOD[:1]))
    (packed,) = query(server.database_url, "SELECT rewards FROM edges WHERE model_id = ?",
                      (model["id"],))[0]
    assert bytes(packed) == struct.pack("<3d", 1.0, -1.0, 0.5)


def test_a_vector_request_over_many_batches_is_all_or_nothing(databases):
    """Staged three lines at a time: a bad line in a later batch undoes the earlier ones, and
    a good request keeps each key's last line."""
    from app.sdk.client import Client
    from tests.service.api.store_helpers import server_with

    with server_with(databases, ingest_batch_lines=3) as server, \
            Client(server.base_url, retries=0) as client:
        register(client, "batches")
        model = create(client, "batches", components=NAMES)
        lines = [{"src": s, "action": 0, "dst": s + 1, "reward": [s, -s, 0.5], "visits": s}
                 for s in range(9)]
        bad = [*lines[:7], {"src": 7, "action": 0, "dst": 8, "reward": [1.0, 2.0]}]
        problem = assert_problem(post_edges(client.http, model["id"], ndjson(bad)), 422,
                                 line=8)
        assert "has 2 values" in problem["detail"]
        assert stored_rows(server, model["id"]) == []
        again = [{"src": 0, "action": 0, "dst": 1, "reward": [9, 9, 9], "visits": 99}]
        r = post_edges(client.http, model["id"], ndjson(lines + again))
        assert r.status_code == 200, r.text
        rows = stored_rows(server, model["id"])
        assert len(rows) == 9
        assert rows[0] == (0, 0, 1, None, None, [9.0, 9.0, 9.0], 99)
        assert rows[5] == (5, 0, 6, None, None, [5.0, -5.0, 0.5], 5)
