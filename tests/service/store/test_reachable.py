"""The one recursive query that loads what a start reaches, on SQLite and PostgreSQL 15+,
against a breadth-first search on random graphs (cycles, self-loops, other models' edges)."""

from __future__ import annotations

import random
from collections import deque

import numpy as np
import pytest
from sqlalchemy.orm import Session

from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store.db import session_factory, write_session


def test_postgresql_is_15_or_newer(engine):
    if engine.dialect.name != "postgresql":
        pytest.skip("PostgreSQL only")
    with engine.connect() as conn:
        version = int(conn.exec_driver_sql("SHOW server_version_num").scalar_one())
    assert version >= 150000


def random_edges(rng: random.Random, n_states: int, n_actions: int, density: float):
    edges = {}
    for s in range(n_states):
        for a in range(n_actions):
            if rng.random() < density:
                edges[(s, a)] = rng.randrange(n_states)  # cycles and self-loops included
    return edges


def reachable(edges: dict[tuple[int, int], int], start: int) -> set[int]:
    seen, todo = {start}, deque([start])
    out: dict[int, list[int]] = {}
    for (s, _), d in edges.items():
        out.setdefault(s, []).append(d)
    while todo:
        for d in out.get(todo.popleft(), []):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


@pytest.mark.parametrize("seed", range(6))
def test_reachable_subgraph_equals_a_breadth_first_search(engine, seed):
    rng = random.Random(seed)
    n_states, n_actions = rng.choice([(30, 2), (200, 3), (1000, 4)])
    density = rng.choice([0.3, 0.6, 0.9])
    mine = random_edges(rng, n_states, n_actions, density)
    other = random_edges(rng, n_states, n_actions, 0.9)  # must never widen the reach
    with write_session(session_factory(engine)) as session:
        env = env_repo.create_env(session, name=f"reach-{seed}-{rng.random()}", n_states=n_states,
                                  n_actions=n_actions, start=0, goals=[n_states - 1], horizon=50)
        ids = [model_repo.create_model(session, env, task=t, algorithm="external", gamma=0.9).id
               for t in ("mine", "other")]
        for model_id, edges in zip(ids, (mine, other), strict=True):
            edge_repo.upsert_edges(session, [(model_id, s, a, d, float(s), None if a else 1.0, 1)
                                        for (s, a), d in edges.items()])
    with Session(engine) as session:
        for start in [*rng.sample(range(n_states), 8), 0]:
            loaded = edge_repo.load_edges(session, ids[0], 0.9, start=start)
            reach = reachable(mine, start)
            want = sorted((s, a, d) for (s, a), d in mine.items() if s in reach)
            got = list(zip(loaded.src.tolist(), loaded.action.tolist(), loaded.dst.tolist(),
                           strict=True))
            assert got == want, (seed, start)
            assert np.isnan(loaded.reward).tolist() == [a != 0 for _, a, _ in want]
        whole = edge_repo.load_edges(session, ids[0], 0.9)
        assert len(whole) == len(mine)


def test_a_long_chain_recurses_to_its_end(engine):
    """A path of 5000 states: one recursive query, however deep."""
    n = 5000
    with write_session(session_factory(engine)) as session:
        env = env_repo.create_env(session, name=f"chain-{random.random()}", n_states=n + 1,
                                  n_actions=1, start=0, goals=[n], horizon=n)
        model_id = model_repo.create_model(session, env, task="t", algorithm="external",
                                           gamma=1.0).id
        edge_repo.upsert_edges(session, [(model_id, s, 0, s + 1, 0.0, 1.0, 1) for s in range(n)])
    with Session(engine) as session:
        assert len(edge_repo.load_edges(session, model_id, 1.0, start=1)) == n - 1
        assert len(edge_repo.load_edges(session, model_id, 1.0, start=n - 3)) == 3
