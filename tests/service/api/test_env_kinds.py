"""``POST /envs`` by kind: the server builds the env (grid, gymnasium, mo-gymnasium), and a
compose's path speaks the env's language (observations, action names)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from app.envs import registry
from app.sdk.server_process import running_server
from tests.helpers import (
    assert_problem,
    ndjson,
    post_edges,
    stored_counts,
    stored_edges,
    unique_name,
)
from tests.service.api.store_helpers import npy, put_table

gymnasium = pytest.importorskip("gymnasium")
mo_gymnasium = pytest.importorskip("mo_gymnasium")

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _upload_components(http, env_name: str, mdp) -> dict[str, int]:
    """One sealed scalar model per reward component, every edge of the env with its reward."""
    s, a = np.nonzero(mdp.next_state >= 0)
    ids = {}
    for task in mdp.tasks:
        r = http.post(f"/envs/{env_name}/models",
                      json={"task": task, "algorithm": "external", "gamma": 1.0})
        assert r.status_code == 201, r.text
        model = r.json()["id"]
        edges = [{"src": int(i), "action": int(j), "dst": int(mdp.next_state[i, j]), "q": 0.0,
                  "reward": float(mdp.rewards[task][i, j])} for i, j in zip(s, a, strict=True)]
        assert post_edges(http, model, ndjson(edges)).status_code == 200
        assert http.post(f"/models/{model}/seal").status_code == 200
        ids[task] = model
    return ids


def test_an_mo_gymnasium_env_by_id_composes_and_replays(client, server):
    name = unique_name("dst")
    r = client.http.post("/envs", json={"name": name, "kind": "mo-gymnasium",
                                        "params": {"id": "deep-sea-treasure-v0"}})
    assert r.status_code == 201, r.text
    env = r.json()
    assert (env["n_states"], env["n_actions"], env["horizon"], env["start"]) == (144, 4, 100, 0)
    assert env["reward_names"] == ["treasure", "time"]
    assert env["action_names"] == ["up", "down", "left", "right"]
    assert len(env["goals"]) == 10
    assert env["params"]["id"] == "deep-sea-treasure-v0" and env["params"]["method"] == "step"
    assert client.http.get(f"/envs/{name}").json() == env

    mdp = registry.build("mo-gymnasium", {"id": "deep-sea-treasure-v0"}).mdp
    ids = _upload_components(client.http, name, mdp)
    front = np.asarray(gymnasium.make("deep-sea-treasure-v0").unwrapped.pareto_front(1.0))
    for w in ([1.0, 0.2], [0.5, 0.5], [0.1, 0.9]):
        result = client.compose({"env": name, "terms": [
            {"model": ids["treasure"], "weight": w[0]}, {"model": ids["time"], "weight": w[1]}]})
        assert result["return"] == pytest.approx(float((front @ np.array(w)).max()), abs=1e-4)
        path = result["path"]
        for step, after in itertools.pairwise(path):
            assert step["next_observation"] == after["observation"]
        # replay: from the env's reset, the observations and action names of the path
        real = mo_gymnasium.make("deep-sea-treasure-v0")
        obs, _ = real.reset(seed=0)
        names = env["action_names"]
        total = np.zeros(2)
        for step in path:
            assert obs.tolist() == step["observation"]
            obs, reward, terminated, _, _ = real.step(names.index(step["action_name"]))
            assert obs.tolist() == step["next_observation"]
            total += reward
        assert terminated
        assert [t["return"] for t in result["term_returns"]] == pytest.approx(total.tolist())


def test_a_gymnasium_env_with_kwargs(client):
    name = unique_name("lake")
    r = client.http.post("/envs", json={
        "name": name, "kind": "gymnasium",
        "params": {"id": "FrozenLake-v1", "kwargs": {"is_slippery": False}}, "horizon": 30})
    assert r.status_code == 201, r.text
    env = r.json()
    assert (env["n_states"], env["n_actions"], env["horizon"]) == (16, 4, 30)  # given: kept
    assert env["reward_names"] == ["reward"] and env["goals"] == [5, 7, 11, 12, 15]
    assert env["params"]["kwargs"] == {"is_slippery": False}


def test_an_npy_q_table_on_an_imported_env_takes_its_transitions(client, server):
    """The table carries only Q; the server reads ``next_state`` from the env it imported,
    which here is checked against gymnasium's own ``P`` (terminal states have no edges)."""
    name = unique_name("lake")
    r = client.http.post("/envs", json={
        "name": name, "kind": "gymnasium",
        "params": {"id": "FrozenLake-v1", "kwargs": {"is_slippery": False}}})
    assert r.status_code == 201, r.text
    model = client.http.post(f"/envs/{name}/models", json={
        "task": "reward", "algorithm": "q-learning", "gamma": 0.9}).json()["id"]
    p = gymnasium.make("FrozenLake-v1", is_slippery=False).unwrapped.P
    terminal = set(r.json()["goals"])
    q = np.arange(16 * 4, dtype=np.float64).reshape(16, 4) / 7
    q[sorted(terminal)] = np.nan  # never read: a terminal state has no actions
    response = put_table(client.http, model, npy(q), "application/x-npy")
    assert response.status_code == 200, response.text
    expected = [(s, a, p[s][a][0][1], q[s, a]) for s in range(16) if s not in terminal
                for a in range(4)]
    assert all(len(p[s][a]) == 1 for s in range(16) for a in range(4))
    stored = stored_edges(server.database_url, model)
    assert [(s, a, d) for s, a, d, *_ in stored] == [e[:3] for e in expected]
    assert [e[3] for e in stored] == pytest.approx([e[3] for e in expected])


@pytest.mark.parametrize(("kind", "params", "n_states", "goals"), [
    ("gymnasium", {"id": "FrozenLake-v1"}, 16, [5, 7, 11, 12, 15]),  # slippery by default
    ("grid", {"size": 4, "slip": 0.1}, 16, [15]),
])
def test_a_stochastic_env_by_kind_says_so(client, kind, params, n_states, goals):
    name = unique_name("ice")
    r = client.http.post("/envs", json={"name": name, "kind": kind, "params": params})
    assert r.status_code == 201, r.text
    env = r.json()
    assert (env["n_states"], env["goals"], env["dynamics"]) == (n_states, goals, "stochastic")
    assert client.http.get(f"/envs/{name}").json()["dynamics"] == "stochastic"
    same = client.http.post("/envs", json={"name": unique_name("ice"), "kind": kind,
                                           "params": params, "dynamics": "stochastic"})
    assert same.status_code == 201, same.text
    flat = {**params, "slip": 0.0} if kind == "grid" else {**params,
                                                            "kwargs": {"is_slippery": False}}
    r = client.http.post("/envs", json={"name": unique_name("flat"), "kind": kind,
                                        "params": flat})
    assert r.json()["dynamics"] == "deterministic"


def test_a_grid_by_kind(client):
    name = unique_name("grid")
    r = client.http.post("/envs", json={"name": name, "kind": "grid", "params": {"size": 4}})
    assert r.status_code == 201, r.text
    env = r.json()
    assert (env["n_states"], env["n_actions"], env["goals"]) == (16, 2, [15])
    assert env["reward_names"] == ["path", "gold", "hazard", "step-cost"]


@pytest.mark.parametrize(
    ("body", "says", "members"),
    [
        ({"kind": "mo-gymnasium", "params": {"id": "deep-sea-treasur-v0"}},
         "deep-sea-treasure-v0", {"field": "params.id"}),
        ({"kind": "mo-gymnasium", "params": {"id": "resource-gathering-v0"}},
         "never their probabilities", {}),
        ({"kind": "gymnasium", "params": {"id": "FrozenLake-v1"}, "dynamics": "deterministic"},
         "is stochastic", {"field": "dynamics"}),
        ({"kind": "gymnasium", "params": {"id": "CartPole-v1"}}, "Box", {}),
        ({"kind": "gymnasium", "params": {"id": "FrozenLake-v1", "kwargs": {"nope": 1}}},
         "nope", {"field": "params.kwargs"}),
        ({"kind": "gymnasium", "params": {"ids": "FrozenLake-v1"}}, "no setting 'ids'", {}),
        ({"kind": "grid", "params": {"size": "4"}}, "size", {"field": "params.size"}),
        ({"kind": "no-such-kind"}, "not a registered env kind", {"field": "kind"}),
        ({"kind": "query", "params": {"corpus": "/etc/passwd"}}, "names a file",
         {"field": "params"}),
        ({}, "n_states", {}),
        ({"kind": "grid", "n_states": 4}, "n_actions", {}),
    ],
    ids=lambda v: str(v)[:40],
)
def test_bad_env_requests_store_nothing(client, server, body, says, members):
    before = stored_counts(server.database_url)
    r = client.http.post("/envs", json={"name": unique_name("bad"), **body})
    problem = assert_problem(r, 422, **members)
    assert says in problem["detail"]
    assert stored_counts(server.database_url) == before


def test_unknown_id_lists_close_matches(client):
    r = client.http.post("/envs", json={"name": unique_name("x"), "kind": "mo-gymnasium",
                                        "params": {"id": "fruit-tre-v0"}})
    assert "fruit-tree-v0" in assert_problem(r, 422)["close_matches"]


def test_the_env_states_cap(databases):
    with running_server(databases.new("envcap"), env={"QSTORE_MAX_ENV_STATES": "200"}) as base:
        import httpx

        with httpx.Client(base_url=base) as http:
            r = http.post("/envs", json={"name": "m", "kind": "mo-gymnasium",
                                         "params": {"id": "deep-sea-treasure-mirrored-v0"}})
            problem = assert_problem(r, 422, limit="max_env_states")
            assert "200" in problem["detail"] and "QSTORE_MAX_ENV_STATES" in problem["detail"]
            ok = http.post("/envs", json={"name": "d", "kind": "mo-gymnasium",
                                          "params": {"id": "deep-sea-treasure-v0"}})
            assert ok.status_code == 201, ok.text
            assert [e["name"] for e in http.get("/envs").json()] == ["d"]


def test_hand_registered_envs_have_no_observations(client):
    name = unique_name("chain")
    r = client.http.post("/envs", json={"name": name, "n_states": 3, "n_actions": 1,
                                        "goals": [2]})
    assert r.status_code == 201 and r.json()["reward_names"] is None
    model = client.http.post(f"/envs/{name}/models",
                             json={"task": "t", "algorithm": "external", "gamma": 1.0}).json()
    edges = [{"src": 0, "action": 0, "dst": 1, "q": 0, "reward": 1},
             {"src": 1, "action": 0, "dst": 2, "q": 0, "reward": 1}]
    post_edges(client.http, model["id"], ndjson(edges))
    client.http.post(f"/models/{model['id']}/seal")
    result = client.compose({"env": name, "terms": [{"model": model["id"], "weight": 1}]})
    assert [(s["observation"], s["next_observation"]) for s in result["path"]] == [
        (None, None), (None, None)]


def test_a_grid_path_carries_its_state_ids_as_observations(client):
    name = unique_name("grid")
    client.http.post("/envs", json={"name": name, "kind": "grid", "params": {"size": 3}})
    mdp = registry.build("grid", {"size": 3}).mdp
    ids = _upload_components(client.http, name, mdp)
    result = client.compose({"env": name, "terms": [{"model": ids["path"], "weight": 1}]})
    assert [s["observation"] for s in result["path"]] == [s["state"] for s in result["path"]]
    assert result["path"][-1]["next_observation"] == 8


def test_qstore_env_add(server):
    import json
    import subprocess
    import sys

    name = unique_name("cli-dst")
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "env", "add", name, "--json",
         "mo-gymnasium:deep-sea-treasure-concave-v0", "--server", server.base_url],
        capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    env = json.loads(done.stdout)
    assert (env["name"], env["kind"], env["reward_names"]) == (
        name, "mo-gymnasium", ["treasure", "time"])
    bad = subprocess.run(
        [sys.executable, "-m", "app.cli", "env", "add", unique_name("x"),
         "gymnasium:FrozenLake-v1", "--json", "--kwargs", '{"is_slipery": true}',
         "--server", server.base_url],
        capture_output=True, text=True, timeout=120, check=False)
    assert bad.returncode == 1
    assert "is_slipery" in json.loads(bad.stderr)["detail"]
