"""Loading a vector-reward model's edges: ``[k, E]`` rewards, one load per model however many
of its components a compose names, from the env's start and from any other."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import staging
from app.service.store.ingest import Bounds, parse_lines
from app.service.store.subgraph import cache_key, load_graph

NAMES = ("treasure", "time")
# a chain 0 → 1 → 2 → 3 (goal) with a shortcut 1 → 3, and an edge 5 → 6 off the chain
EDGES = [(0, 0, 1, [1.0, -1.0]), (1, 0, 2, [0.0, -1.0]), (1, 1, 3, [5.0, -4.0]),
         (2, 0, 3, [2.0, -1.0]), (5, 0, 6, [9.0, 9.0])]


def store(session: Session, model_id: int, edges, components=()) -> None:
    lines = [(b'{"src":%d,"action":%d,"dst":%d,"reward":%s}' % (s, a, d, str(r).encode()))
             for s, a, d, r in edges]
    rows = parse_lines(lines, list(range(1, len(lines) + 1)), Bounds(10, 2, components))
    conn = session.connection()
    staging.open_staging(conn)
    staging.stage_edges(conn, rows, vector=bool(components))
    assert staging.merge_staged(conn, model_id) == len(edges)


def test_a_vector_model_loads_as_k_rows_of_rewards_once_per_compose(session, monkeypatch):
    env = env_repo.create_env(session, name="dst", n_states=10, n_actions=2, start=0, goals=[3],
                              horizon=10)
    model = model_repo.create_model(session, env, task="explore", algorithm="external", gamma=1.0,
                                    components=list(NAMES))
    store(session, model.id, EDGES, NAMES)
    ref = model_repo.get_model_refs(session, [model.id])[model.id]
    assert ref.components == NAMES

    whole = edge_repo.load_edges(session, model.id, 1.0, components=NAMES)
    assert whole.reward.shape == (2, len(EDGES))
    np.testing.assert_array_equal(whole.reward.T, [r for *_, r in EDGES])
    assert np.isnan(whole.q).all() and whole.components == NAMES
    reached = edge_repo.load_edges(session, model.id, 1.0, start=1, components=NAMES)
    assert reached.src.tolist() == [1, 1, 2]
    np.testing.assert_array_equal(reached.reward.T, [r for *_, r in EDGES[1:4]])

    calls = []
    real = edge_repo.load_edges

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(edge_repo, "load_edges", counting)
    graph = load_graph(session, env, [ref, ref, ref], 0, ["time", "treasure", "time"])
    assert calls == [model.id]
    assert graph.n_terms == 3 and graph.n_edges == 4
    assert [m.component for m in graph.meta] == ["time", "treasure", "time"]
    np.testing.assert_array_equal(graph.reward[0], graph.reward[2])
    by_edge = {(int(graph.states[graph.src_of(np.array([e]))[0]]), int(graph.action[e])):
               graph.reward[:, e].tolist() for e in range(graph.n_edges)}
    assert by_edge[(1, 1)] == [-4.0, 5.0, -4.0]
    assert cache_key([ref, ref], 0, ["time", "treasure"]) != cache_key([ref, ref], 0,
                                                                       ["treasure", "time"])


def test_an_empty_vector_model_loads_as_k_empty_rows(session):
    env = env_repo.create_env(session, name="empty", n_states=4, n_actions=1, start=0, goals=[3],
                              horizon=10)
    model = model_repo.create_model(session, env, task="t", algorithm="external", gamma=1.0,
                                    components=["a", "b", "c"])
    edges = edge_repo.load_edges(session, model.id, 1.0, components=("a", "b", "c"))
    assert edges.reward.shape == (3, 0) and len(edges) == 0
