"""Sealed models' snapshots (app/service/store/snapshots.py), on SQLite and PostgreSQL: exact
columns in
the smallest dtypes, chunks, and a snapshot that is stale or damaged is rebuilt, never served."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session

from app.core.graph import ModelEdges, build_graph
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import snapshots
from app.service.store.subgraph import GraphCache, load_graph
from app.service.store.tables import Env
from tests.core.test_graph_build import assert_same_graph

BIG = 2**40 + 3
EDGES = [  # (src, action, dst, q, reward, visits), in key order
    (0, 0, 1, 1.5, 2.0, 3),
    (0, 1, 2, -0.25, None, 0),
    (1, 0, 2, 1e300, -7.0, 2**33),
    (2, 1, 0, 0.0, 0.125, 1),
]


def sealed_model(engine: Engine, name: str, edges=EDGES, n_states: int = 3) -> tuple[Env, int]:
    with Session(engine, expire_on_commit=False) as session:
        env = env_repo.create_env(session, name=name, n_states=n_states, n_actions=2, start=0,
                                  goals=[n_states - 1], horizon=10)
        model = model_repo.create_model(session, env, task="t", algorithm="external", gamma=0.5)
        edge_repo.upsert_edges(session, [(model.id, *e) for e in edges])
        model_repo.seal_model(session, model)
        session.commit()
        return env, model.id


def ref(engine: Engine, model_id: int) -> model_repo.ModelRef:
    with Session(engine) as session:
        return model_repo.get_model_refs(session, [model_id])[model_id]


def same_edges(got: ModelEdges, want: ModelEdges) -> None:
    for name in snapshots.COLUMNS:
        a, b = getattr(got, name), getattr(want, name)
        assert np.array_equal(a, b, equal_nan=True), name


def test_columns_are_exact_in_the_smallest_dtypes() -> None:
    edges = ModelEdges(
        src=np.array([0, 5, BIG]), action=np.array([0, 1, 3]), dst=np.array([5, BIG, 0]),
        q=np.array([0.1, -0.0, 1e-310]), reward=np.array([np.nan, 2.5, -1e308]),
        visits=np.array([0, 70_000, 1]), gamma=0.5)
    layout, block = snapshots.encode(edges)
    dtypes = {c["name"]: np.dtype(c["dtype"]) for c in layout}
    assert dtypes == {"src": np.int64, "action": np.int8, "dst": np.int64, "q": np.float64,
                      "reward": np.float64, "visits": np.int32}
    assert all(c["offset"] % 8 == 0 for c in layout)
    decoded = snapshots.decode(layout, block, 0.5, edges.meta)
    assert decoded is not None
    same_edges(decoded, edges)
    assert math.copysign(1.0, decoded.q[1]) == -1.0  # bit for bit: the sign of −0.0 too
    small = ModelEdges(*(np.array(c) for c in ([1, 2], [0, 1], [2, 30_000], [0.0, 1.0],
                                                [1.0, 2.0], [1, 1])), gamma=0.5)
    dtypes = {c["name"]: np.dtype(c["dtype"]) for c in snapshots.encode(small)[0]}
    assert (dtypes["src"], dtypes["dst"], dtypes["visits"]) == (np.int8, np.int16, np.int8)


def test_a_reward_of_k_components_is_k_columns() -> None:
    rewards = np.array([[1.0, 2.0, np.nan], [-3.0, 0.5, 4.0]])
    edges = ModelEdges(np.array([0, 1, 2]), np.zeros(3, dtype=np.int64), np.array([1, 2, 0]),
                       np.array([0.0, np.nan, 1.0]), rewards, np.ones(3, dtype=np.int64), 0.5,
                       components=("time", "treasure"))
    layout, block = snapshots.encode(edges)
    reward = next(c for c in layout if c["name"] == "reward")
    assert reward["shape"] == [2, 3] and reward["count"] == 6
    decoded = snapshots.decode(layout, block, 0.5, edges.meta, ("time", "treasure"))
    assert decoded is not None
    same_edges(decoded, edges)
    assert decoded.components == ("time", "treasure")
    assert decoded.reward.base is not None  # a view into the block, not a copy
    np.testing.assert_array_equal(decoded.component("treasure").reward, rewards[1])
    # a block that does not fit the model's components is not served
    assert snapshots.decode(layout, block, 0.5, edges.meta) is None
    assert snapshots.decode(layout, block, 0.5, edges.meta, ("a", "b", "c")) is None


def test_a_sealed_models_snapshot_holds_its_edges_in_chunks(engine, monkeypatch) -> None:
    monkeypatch.setattr(snapshots, "CHUNK_BYTES", 16)  # several chunks of one small block
    _, model_id = sealed_model(engine, "snap-chunks")
    assert snapshots.store(engine, model_id)
    with engine.connect() as conn:
        chunks = conn.execute(text("SELECT count(*) FROM snapshot_chunks WHERE model_id = :m"),
                              {"m": model_id}).scalar_one()
    assert chunks > 4
    with Session(engine) as session:
        got = snapshots.read(session, ref(engine, model_id))
        want = edge_repo.load_edges(session, model_id, 0.5)
    assert got is not None
    same_edges(got, want)
    assert got.src.dtype == np.int8 and got.visits.dtype == np.int64  # 2^33 visits
    assert math.isnan(got.reward[1])


def test_a_seal_reads_the_models_rows_in_bounded_pieces(engine, monkeypatch) -> None:
    """The seal gets the edge table's rows a piece at a time (on PostgreSQL while the query
    is still sending them, not as one result that libpq holds whole) into columns that grow
    in place; a walk's load gets the same edges."""
    chain = [(s, 0, s + 1, s / 8, float(s % 3), s + 1) for s in range(50)]
    _, model_id = sealed_model(engine, "snap-pieces", chain, n_states=51)
    monkeypatch.setattr(edge_repo, "_FETCH_ROWS", 8)
    fetched: list[int] = []
    states: list[str] = []
    row_pieces = edge_repo.row_pieces

    @contextmanager
    def counting(session: Session, sql: str, params: tuple[Any, ...]) -> Iterator[Any]:
        with row_pieces(session, sql, params) as pieces:
            def counted() -> Iterator[Any]:
                for piece in pieces:
                    fetched.append(len(piece))
                    if engine.dialect.name == "postgresql":
                        info = session.connection().connection.driver_connection.info
                        states.append(info.transaction_status.name)
                    yield piece
            yield counted()

    monkeypatch.setattr(edge_repo, "row_pieces", counting)
    assert snapshots.store(engine, model_id)
    assert fetched == [8] * 6 + [2]
    if engine.dialect.name == "postgresql":
        assert states[0] == "ACTIVE"  # the query still running: its rows not all received
    with Session(engine) as session:
        got = snapshots.read(session, ref(engine, model_id))
        walked = edge_repo.load_edges(session, model_id, 0.5, start=0)
    assert got is not None and len(got) == 50
    same_edges(got, walked)
    assert got.q.tolist() == [s / 8 for s in range(50)] and got.visits[-1] == 50


@pytest.mark.parametrize("damage", ["revision", "crc", "bytes", "missing-chunk", "none"])
def test_a_stale_or_damaged_snapshot_is_rebuilt_never_served(engine, damage,
                                                             monkeypatch) -> None:
    # several chunks: a read that stops at the first bad one leaves the rest of its query
    # unread, and the same session goes on to the edge table
    monkeypatch.setattr(snapshots, "CHUNK_BYTES", 16)
    env, model_id = sealed_model(engine, f"snap-{damage}")
    assert snapshots.store(engine, model_id)
    sql = {
        "revision": "UPDATE snapshots SET revision = revision - 1 WHERE model_id = :m",
        "crc": "UPDATE snapshot_chunks SET crc32 = crc32 + 1 WHERE model_id = :m",
        # the stored bytes changed, the checksum did not: read as the damage it is
        "bytes": "UPDATE snapshot_chunks SET data = :d WHERE model_id = :m",
        "missing-chunk": "DELETE FROM snapshot_chunks WHERE model_id = :m",
        "none": "DELETE FROM snapshots WHERE model_id = :m",
    }[damage]
    with Session(engine) as session:
        good = snapshots.read(session, ref(engine, model_id))
        assert good is not None
        n_bytes = session.execute(text("SELECT n_bytes FROM snapshots WHERE model_id = :m"),
                                  {"m": model_id}).scalar_one()
    with engine.begin() as conn:
        conn.execute(text(sql), {"m": model_id, "d": b"\x01" * n_bytes})
    model = ref(engine, model_id)
    with Session(engine) as session:
        assert snapshots.read(session, model) is None
        edges, from_snapshot = snapshots.load(session, model)
        assert not from_snapshot
        same_edges(edges, edge_repo.load_edges(session, model_id, 0.5))
    with Session(engine) as session:
        # rebuilt for the model's revision: the next load is served by it
        again, from_snapshot = snapshots.load(session, model)
        assert from_snapshot
        same_edges(again, edges)
        graph = load_graph(session, env, [model, model], 0)
    assert graph.n_terms == 2 and graph.stats.edges_per_term == (4, 4)


def test_a_model_still_training_gets_no_snapshot(engine) -> None:
    with Session(engine) as session:
        env = env_repo.create_env(session, name="snap-training", n_states=3, n_actions=2, start=0,
                                  goals=[2], horizon=10)
        model = model_repo.create_model(session, env, task="t", algorithm="external", gamma=0.5)
        edge_repo.upsert_edges(session, [(model.id, *e) for e in EDGES])
        session.commit()
        model_id = model.id
    assert not snapshots.store(engine, model_id)
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM snapshots WHERE model_id = :m"),
                            {"m": model_id}).scalar_one() == 0


def test_a_graph_past_the_cache_bound_is_not_kept_and_evicts_nothing(engine) -> None:
    env, model_id = sealed_model(engine, "snap-cache")
    model = ref(engine, model_id)
    with Session(engine) as session:
        graph = load_graph(session, env, [model], 0)
    assert graph.n_edges == 4
    cache = GraphCache(max_edges=4)
    cache.put((0, ((1, 1),)), graph)
    cache.put((0, ((2, 1),)), graph)  # both together are past the bound: the older goes
    assert cache.get((0, ((1, 1),))) is None and cache.get((0, ((2, 1),))) is graph
    small = GraphCache(max_edges=3)
    small.put((0, ((1, 1),)), graph)
    assert len(small) == 0


def test_q_and_rewards_narrow_only_where_every_value_comes_back() -> None:
    def dtype_of(values: list[float]) -> np.dtype[Any]:
        n = len(values)
        edges = ModelEdges(np.arange(n), np.zeros(n, dtype=np.int64), np.arange(n) + 1,
                           np.array(values), np.array(values), np.ones(n, dtype=np.int64), 1.0)
        layout, block = snapshots.encode(edges)
        decoded = snapshots.decode(layout, block, 1.0, edges.meta)
        assert decoded is not None
        same_edges(decoded, edges)
        assert np.array_equal(np.signbit(decoded.q), np.signbit(edges.q))
        return np.dtype(next(c["dtype"] for c in layout if c["name"] == "q"))

    assert dtype_of([-1.0, 0.0, 10.0]) == np.int8
    assert dtype_of([-1.0, 300.0]) == np.int16
    assert dtype_of([2.0**31]) == np.float32  # past int32, a power of two
    assert dtype_of([-0.0, 1.0]) == np.float32  # an integer would lose the sign
    assert dtype_of([np.nan, 1.0]) == np.float32
    assert dtype_of([0.5, -0.25, 2.0**100]) == np.float32
    assert dtype_of([0.1]) == np.float64
    assert dtype_of([1e-310]) == np.float64
    assert dtype_of([2.0**60 + 2.0**8]) == np.float64  # whole, but not a float32


def test_a_graph_of_narrow_snapshots_is_the_graph_of_their_edges() -> None:
    rng = np.random.default_rng(3)
    n, k = 400, 3
    src = np.sort(rng.integers(0, 120, n))
    action = rng.integers(0, k, n)
    keep = np.unique(src * k + action, return_index=True)[1]
    terms = []
    for seed in (1, 2):
        r = np.random.default_rng(seed)
        m = len(keep)
        terms.append(ModelEdges(src[keep], action[keep], src[keep] + 1 + action[keep],
                                r.integers(-5, 6, m) / 4, r.integers(-5, 6, m) * 1.0,
                                r.integers(1, 9, m), 1.0))
    decoded = [snapshots.decode(*snapshots.encode(t), 1.0, t.meta) for t in terms]
    assert all(d is not None for d in decoded)
    narrow = [d for d in decoded if d is not None]
    assert {(d.q.dtype, d.reward.dtype) for d in narrow} == {(np.dtype(np.float32),
                                                              np.dtype(np.int8))}
    goals = np.array([121])
    assert_same_graph(build_graph(narrow, k, 0, goals), build_graph(terms, k, 0, goals))
