"""The measure of issue 12: FrozenLake on ice (4×4 and 8×8, Gymnasium's default
``is_slippery=True``), imported by id, recorded by ``qstore record --policy random`` and
composed over HTTP with ``exact``:

- the answer's ``expected_return`` equals an independent value iteration (app/rl/expected.py,
  no compose code) on the same empirical counts, read back from the store, to 1e-9;
- its policy, evaluated on the env's **true** ``P``, approaches the true optimum as more
  episodes are recorded: the regret from many episodes is a small fraction of the regret from
  few (fixed seeds, so the numbers are the same on every run).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="the extra 'gym' is not installed")

from app.cli import main as cli
from app.core.mdp import StochasticMDP
from app.envs.registry import build
from app.rl.expected import optimal, policy_table, policy_value
from app.sdk.client import Client

LAKES = {"4x4": (30, 3000), "8x8": (100, 5000)}
"""Map → (few, many) episodes recorded."""


def params(lake: str) -> dict[str, Any]:
    return {"id": "FrozenLake-v1", "kwargs": {"map_name": lake}}


def record(client: Client, base_url: str, name: str, lake: str, episodes: int) -> int:
    r = client.http.post("/envs", json={"name": name, "kind": "gymnasium",
                                        "params": params(lake)})
    assert r.status_code == 201 and r.json()["dynamics"] == "stochastic", r.text
    cli(["record", "--server", base_url, "--env", name, "--episodes", str(episodes),
         "--seed", "0", "--policy", "random", "--no-progress"])
    (model,) = client.iter_models(env=name)
    return int(model["id"])


def empirical(client: Client, model: int, env: dict[str, Any]) -> StochasticMDP:
    """P̂ = n(s, a, s') / n(s, a) from the stored edges of a model recorded by ``qstore
    record`` (one reward array per component)."""
    edges = list(client.iter_edges(model))
    column = {k: np.array([e[k] for e in edges]) for k in ("src", "action", "dst", "visits")}
    assert (column["visits"] >= 1).all() and column["visits"].dtype.kind == "i"
    rewards = {name: np.array([e["reward"][i] for e in edges], dtype=np.float64)
               for i, name in enumerate(env["reward_names"])}
    return StochasticMDP.from_outcomes(
        name=env["name"], kind="empirical", n_states=env["n_states"],
        action_names=tuple(env["action_names"]), src=column["src"], action=column["action"],
        dst=column["dst"], prob=column["visits"].astype(float), rewards=rewards,
        start=env["start"], goals=np.array(env["goals"]), horizon=env["horizon"])


@pytest.fixture(scope="module", params=list(LAKES))
def lake(request, server) -> dict[str, Any]:
    """Both recordings of one lake, each composed once."""
    name = request.param
    out: dict[str, Any] = {"lake": name, "true": build("gymnasium", params(name)).outcomes}
    with Client(server.base_url) as client:
        for label, episodes in zip(("few", "many"), LAKES[name], strict=True):
            env_name = f"ice-{name}-{label}"
            model = record(client, server.base_url, env_name, name, episodes)
            env = client.get_env(env_name)
            answer = client.compose({"env": env_name, "solver": "exact", "terms": [
                {"model": model, "component": "reward", "weight": 1.0}]})
            out[label] = (env, model, answer, empirical(client, model, env))
    return out


@pytest.mark.parametrize("label", ["few", "many"])
def test_the_expected_return_is_value_iteration_on_the_same_counts(lake, label):
    env, _model, answer, p_hat = lake[label]
    assert p_hat.max_successors == 3  # the ice: the recorded model is stochastic
    oracle = optimal(p_hat, p_hat.rewards["reward"], open_value=-np.inf)
    assert answer["expected_return"] == pytest.approx(oracle.value, abs=1e-9)
    assert answer["expected_returns"][0] == pytest.approx(oracle.value, abs=1e-9)
    # the policy it returns earns that on P̂ too
    table = policy_table(answer["policy"], env["n_states"], env["horizon"])
    assert policy_value(p_hat, p_hat.rewards["reward"], table) == pytest.approx(
        oracle.value, abs=1e-9)


def test_on_the_true_p_it_approaches_the_optimum_with_more_episodes(lake):
    true = lake["true"]
    reward = true.rewards["reward"]
    best = optimal(true, reward).value
    regret = {}
    for label in ("few", "many"):
        env, _model, answer, _ = lake[label]
        table = policy_table(answer["policy"], env["n_states"], env["horizon"])
        regret[label] = best - policy_value(true, reward, table)
    print(f"FrozenLake {lake['lake']}: true optimum {best:.4f}, regret {regret}")
    assert regret["few"] >= -1e-12 and regret["many"] >= -1e-12
    assert regret["many"] < 0.5 * regret["few"], regret  # a clear drop
    assert regret["many"] < 0.15 * best, regret


def test_resource_gathering_is_recorded_with_its_enemies_odds(server):
    """Stepping cannot read the enemy's odds (a 422 that carries the env to register instead);
    ``qstore record`` then estimates them, and the end flag keeps death and survival apart."""
    pytest.importorskip("mo_gymnasium")
    with Client(server.base_url) as client:
        body = {"kind": "mo-gymnasium", "params": {"id": "resource-gathering-v0"}}
        refused = client.http.post("/envs", json={"name": "rg-import", **body})
        assert refused.status_code == 422
        problem = refused.json()
        assert "never their probabilities" in problem["detail"]
        r = client.http.post("/envs", json={"name": "rg", **body, **problem["register"]})
        assert r.status_code == 201, r.text
        env = r.json()
        assert (env["n_states"], env["dynamics"], env["start"]) == (200, "stochastic", 176)
        cli(["record", "--server", server.base_url, "--env", "rg", "--episodes", "3000",
             "--seed", "0", "--policy", "random", "--no-progress"])
        (model,) = client.iter_models(env="rg")
        edges = list(client.iter_edges(int(model["id"])))
        # entering an enemy's cell: killed (end flag 1, enemy −1) or not (flag 0, no reward)
        enemies = {(0, 3), (1, 2)}
        killed = survived = 0
        for e in edges:
            row, col, *_, ended = (e["dst"] // 40, e["dst"] // 8 % 5, e["dst"] // 4 % 2,
                                   e["dst"] // 2 % 2, e["dst"] % 2)
            if (row, col) in enemies:
                assert e["reward"][0] == (-1.0 if ended else 0.0)
                killed += e["visits"] * ended
                survived += e["visits"] * (1 - ended)
        assert killed + survived > 1000
        print(f"resource-gathering: {killed} of {killed + survived} entries killed")
        assert 0.07 < killed / (killed + survived) < 0.13  # the env's 0.1
        both = client.compose({"env": "rg", "terms": [
            {"model": int(model["id"]), "component": "gold", "weight": 1.0},
            {"model": int(model["id"]), "component": "gem", "weight": 1.0}]})
        p_hat = empirical(client, int(model["id"]), env)
        oracle = optimal(p_hat, p_hat.rewards["gold"] + p_hat.rewards["gem"],
                         open_value=-np.inf)
        assert both["expected_return"] == pytest.approx(oracle.value, abs=1e-9)
        # both resources by the way round the enemies, at no risk: 2 within the horizon
        assert both["expected_return"] == pytest.approx(2.0, abs=1e-9)
        assert both["expected_returns"][:2] == pytest.approx([1.0, 1.0], abs=1e-9)


def sealed_model(client: Client, env: str, task: str, line: str) -> int:
    """A model of ``task`` with one edge, sealed: what a term names."""
    from app.contract.models import ModelCreate

    model = int(client.create_model(env, ModelCreate(task=task, algorithm="external",
                                                     gamma=1.0))["id"])
    client.post_edges(model, line.encode())
    client.seal(model)
    return model


def test_composed_on_the_true_dynamics_it_is_the_true_optimum(server):
    """``"dynamics": "true"``: the env's own P and rewards, whatever its models recorded."""
    true = build("gymnasium", params("4x4")).outcomes
    reward = true.rewards["reward"]
    with Client(server.base_url) as client:
        model = record(client, server.base_url, "ice-true", "4x4", 20)  # it knows little
        terms = [{"model": model, "component": "reward", "weight": 1.0}]
        recorded = client.compose({"env": "ice-true", "terms": terms})
        answer = client.compose({"env": "ice-true", "terms": terms, "dynamics": "true"})
        best = optimal(true, reward).value
        assert answer["expected_return"] == pytest.approx(best, abs=1e-9)
        assert recorded["expected_return"] != pytest.approx(best, abs=1e-3)
        assert "the env's own model" in answer["guarantee"]
        table = policy_table(answer["policy"], true.n_states, true.horizon)
        assert policy_value(true, reward, table) == pytest.approx(best, abs=1e-9)
        # a grid with slip, two tasks by their models' names
        r = client.http.post("/envs", json={"name": "slip-true", "kind": "grid",
                                            "params": {"size": 4, "slip": 0.2}})
        assert r.status_code == 201, r.text
        line = '{"src":0,"action":0,"dst":1,"reward":1.0,"visits":1}\n'
        path, gold = (sealed_model(client, "slip-true", t, line) for t in ("path", "gold"))
        grid = build("grid", {"size": 4, "slip": 0.2}).outcomes
        both = client.compose({"env": "slip-true", "dynamics": "true", "terms": [
            {"model": path, "weight": 1.0}, {"model": gold, "weight": 2.0}]})
        want = optimal(grid, grid.composed_reward({"path": 1.0, "gold": 2.0})).value
        assert both["expected_return"] == pytest.approx(want, abs=1e-9)
        # refused: a task the env has no reward for; an env registered by hand
        odd = sealed_model(client, "slip-true", "nope", line)
        bad = client.http.post("/compose", json={"env": "slip-true", "dynamics": "true",
                                                 "terms": [{"model": odd, "weight": 1.0}]})
        assert bad.status_code == 422 and bad.json()["field"] == "terms.0", bad.text
        client.http.post("/envs", json={"name": "hand", "n_states": 2, "n_actions": 1,
                                        "goals": [1], "dynamics": "stochastic"})
        mine = sealed_model(client, "hand", "r", '{"src":0,"action":0,"dst":1,"reward":1.0,'
                                                 '"visits":2}\n')
        bad = client.http.post("/compose", json={"env": "hand", "dynamics": "true",
                                                 "terms": [{"model": mine, "weight": 1.0}]})
        assert bad.status_code == 422 and bad.json()["field"] == "dynamics", bad.text
