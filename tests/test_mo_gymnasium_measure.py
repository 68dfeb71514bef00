"""The measure of issue 8: MO-Gymnasium's own envs, imported by id and explored by
``qstore record --policy random``, compose to the optimum over the env's published Pareto front.

For every deep-sea-treasure variant and fruit-tree at depths 5–7: 5 000 random episodes
recorded as one vector-reward model; for each of 100 weight vectors on the simplex and γ = 1
and 0.99, the composed return equals ``max_v w·v`` over ``pareto_front(γ)``, and the path,
replayed in a fresh env from its first observation through its actions, sees the path's
observations and gives the response's ``term_returns``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

mo_gymnasium = pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
pytest.importorskip("app.envs.kinds.farama.importer",
                    reason="the importer of envs by id is not on this branch")

from app.cli import main as cli  # noqa: E402
from app.sdk.client import Client  # noqa: E402

ENVS = [
    ("deep-sea-treasure-v0", {}), ("deep-sea-treasure-concave-v0", {}),
    ("deep-sea-treasure-mirrored-v0", {}),
    ("fruit-tree-v0", {"depth": 5}), ("fruit-tree-v0", {"depth": 6}),
    ("fruit-tree-v0", {"depth": 7}),
]
GAMMAS = (1.0, 0.99)
WEIGHTS_PER_GAMMA = 100
EPISODES = 5000


def simplex(k: int, n: int, seed: int) -> np.ndarray:
    """``n`` weight vectors on the simplex: its corners, its centre, the rest uniform."""
    rng = np.random.default_rng(seed)
    fixed = np.vstack([np.eye(k), np.full(k, 1.0 / k)])
    return np.vstack([fixed, rng.dirichlet(np.ones(k), n - len(fixed))])


def close(a: float, b: float) -> bool:
    # the envs' rewards are float32: 0.7 arrives as 0.699999988
    return abs(a - b) <= 1e-5 * max(1.0, abs(b))


@pytest.fixture(scope="module", params=ENVS, ids=lambda e: f"{e[0]}{e[1].get('depth', '')}")
def recorded(request, server) -> tuple[dict[str, Any], int]:
    env_id, kwargs = request.param
    name = f"{env_id.removesuffix('-v0')}{kwargs.get('depth', '')}"
    with Client(server.base_url) as client:
        client.request("POST", "/envs", json={
            "name": name, "kind": "mo-gymnasium", "params": {"id": env_id, "kwargs": kwargs}})
        cli(["record", "--server", server.base_url, "--env", name, "--episodes", str(EPISODES),
             "--seed", "0", "--policy", "random", "--no-progress"])
        (model,) = client.iter_models(env=name)
        return client.get_env(name), int(model["id"])


def replay(env_id: str, kwargs: dict[str, Any], path: list[dict[str, Any]], gamma: float,
           k: int) -> np.ndarray:
    """The path played in the env itself: checks each observation, returns the discounted
    vector return."""
    env = mo_gymnasium.make(env_id, **kwargs)
    obs, _ = env.reset(seed=0)
    total = np.zeros(k)
    for t, step in enumerate(path):
        assert np.asarray(obs).tolist() == step["observation"], (t, obs, step)
        obs, reward, terminated, _, _ = env.step(step["action"])
        assert np.asarray(obs).tolist() == step["next_observation"], (t, obs, step)
        total += gamma**t * np.asarray(reward, dtype=np.float64)
    assert terminated  # the path ends on entering a goal: the env's episode ends there too
    env.close()
    return total


def test_composes_equal_the_optimum_over_the_pareto_front(recorded, server):
    env, model = recorded
    env_id, kwargs = env["params"]["id"], env["params"].get("kwargs") or {}
    names = env["reward_names"]
    k = len(names)
    front_env = mo_gymnasium.make(env_id, **kwargs).unwrapped
    composes = 0
    with Client(server.base_url) as client:
        assert client.get_model(model)["components"] == names
        for g, gamma in enumerate(GAMMAS):
            front = np.asarray(front_env.pareto_front(gamma=gamma), dtype=np.float64)
            for w in simplex(k, WEIGHTS_PER_GAMMA, seed=g):
                result = client.compose({"env": env["name"], "gamma": gamma, "terms": [
                    {"model": model, "component": c, "weight": float(wi)}
                    for c, wi in zip(names, w, strict=True)]})
                composes += 1
                optimum = float((front @ w).max())
                assert close(result["return"], optimum), (gamma, w.tolist(), result["return"],
                                                          optimum)
                terms = [t["return"] for t in result["term_returns"]]
                played = replay(env_id, kwargs, result["path"], gamma, k)
                assert all(close(a, b) for a, b in zip(played, terms, strict=True)), (
                    played, terms)
    assert composes >= 200
