"""Helpers of the model-store tests (Q-tables, aliases, queries, auth, limits)."""

from __future__ import annotations

import io
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import httpx
import numpy as np

from app.core.mdp import TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.sdk.server_process import running_server
from app.sdk.worker import env_create
from tests.databases import Databases
from tests.helpers import Server, unique_name


@contextmanager
def server_with(databases: Databases, **settings: object) -> Iterator[Server]:
    """A server of its own on a fresh database, with ``QSTORE_<NAME>`` settings."""
    url = databases.new("custom")
    env = {f"QSTORE_{k.upper()}": str(v) for k, v in settings.items()}
    with running_server(url, env=env) as base_url:
        yield Server(base_url=base_url, database_url=url)


def register(http: httpx.Client, name: str, n_states: int, n_actions: int,
             goals: list[int], **extra: Any) -> dict[str, Any]:
    r = http.post("/envs", json={"name": name, "n_states": n_states, "n_actions": n_actions,
                                 "goals": goals, **extra})
    assert r.status_code == 201, r.text
    return dict(r.json())


def new_model(http: httpx.Client, env: str, task: str = "t", gamma: float = 0.9,
              **extra: Any) -> dict[str, Any]:
    r = http.post(f"/envs/{env}/models",
                  json={"task": task, "algorithm": "external", "gamma": gamma, **extra})
    assert r.status_code == 201, r.text
    return dict(r.json())


def grid(http: httpx.Client, size: int = 5) -> TabularMDP:
    """A right/down built-in grid registered under a name of its own (kind and params as a
    worker registers them, so the server knows its transitions)."""
    mdp = replace(make_grid(size), name=unique_name(f"grid{size}"))
    r = http.post("/envs", json=env_create(mdp).model_dump(mode="json"))
    assert r.status_code == 201, r.text
    return mdp


def sealed_true_model(http: httpx.Client, mdp: TabularMDP, task: str) -> int:
    """A sealed model of ``task`` holding every transition of ``mdp`` with its true reward
    (as a worker that visited each once would record them); its id."""
    from tests.helpers import ndjson, post_edges

    model = int(new_model(http, mdp.name, task, gamma=1.0)["id"])
    src, action = (mdp.next_state >= 0).nonzero()
    reward = mdp.rewards[task]
    body = ndjson({"src": int(s), "action": int(a), "dst": int(mdp.next_state[s, a]), "q": 0.0,
                   "reward": float(reward[s, a]), "visits": 1}
                  for s, a in zip(src, action, strict=True))
    assert post_edges(http, model, body).status_code == 200
    assert http.post(f"/models/{model}/seal").status_code == 200
    return model


def optimal_q(mdp: TabularMDP, reward: np.ndarray, gamma: float) -> np.ndarray:
    """Q* of a right/down grid (a DAG whose moves go to higher states) by one backward pass,
    goals and dead ends bootstrapping 0 as the store's reward recovery does."""
    q = np.zeros(mdp.next_state.shape)
    value = np.zeros(mdp.n_states)
    goal = np.zeros(mdp.n_states, dtype=bool)
    goal[mdp.goals] = True
    for s in range(mdp.n_states - 1, -1, -1):
        for a in range(mdp.n_actions):
            d = mdp.next_state[s, a]
            if d >= 0:
                assert d > s
                q[s, a] = reward[s, a] + gamma * (0.0 if goal[d] else value[d])
        ok = mdp.next_state[s] >= 0
        value[s] = q[s, ok].max() if ok.any() else 0.0
    return q


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def npz(compressed: bool = False, **arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)  # type: ignore[operator]
    return buf.getvalue()


def put_table(http: httpx.Client, model_id: int, body: bytes | dict[str, Any],
              content_type: str = "application/octet-stream", **params: Any) -> httpx.Response:
    if isinstance(body, dict):
        return http.put(f"/models/{model_id}/qtable", json=body, params=params)
    return http.put(f"/models/{model_id}/qtable", content=body, params=params,
                    headers={"Content-Type": content_type})
