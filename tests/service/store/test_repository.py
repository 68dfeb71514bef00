"""The store's SQL modules (envs, models, edges, staging) against a schema built by the real
Alembic migrations (the fixtures in conftest.py: each test's work is rolled back)."""

from __future__ import annotations

import math
from datetime import UTC, datetime

import numpy as np
import pytest
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, text

from app.service.errors import Conflict
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import staging
from app.service.store.db import alembic_config, upgrade
from app.service.store.tables import Env, Model


@pytest.fixture
def env(session) -> Env:
    return env_repo.create_env(session, name="chain", n_states=10, n_actions=2, start=0, goals=[9],
                               horizon=20)


@pytest.fixture
def model(session, env) -> Model:
    return model_repo.create_model(session, env, task="t", algorithm="external", gamma=0.5)


def rows_of(model_id, edges):
    return [(model_id, *e) for e in edges]


def stored(session, model_id):
    return session.execute(
        text("SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = :m"
             " ORDER BY src, action, dst"), {"m": model_id},
    ).all()


def test_migrations_build_the_design_schema(engine):
    insp = inspect(engine)
    assert {"envs", "models", "edges", "aliases", "snapshots", "snapshot_chunks",
            "alembic_version"} <= set(insp.get_table_names())
    assert insp.get_pk_constraint("snapshot_chunks")["constrained_columns"] == ["model_id",
                                                                               "chunk"]
    assert insp.get_pk_constraint("edges")["constrained_columns"] == [
        "model_id", "src", "action", "dst"]
    indexes = {i["name"]: i["column_names"] for i in insp.get_indexes("edges")}
    assert indexes["ix_edges_src_dst_model"] == ["src", "dst", "model_id"]
    assert indexes["ix_edges_dst_model"] == ["dst", "model_id"]
    head = ScriptDirectory.from_config(alembic_config(str(engine.url))).get_current_head()
    with engine.connect() as con:
        assert con.execute(text("SELECT version_num FROM alembic_version")).scalar_one() == head
    assert "reward_names" in {c["name"] for c in insp.get_columns("envs")}


def test_upgrade_is_idempotent(engine):
    upgrade(engine.url.render_as_string(hide_password=False))


def test_each_test_starts_empty(session):
    assert session.execute(text("SELECT count(*) FROM edges")).scalar_one() == 0
    assert env_repo.list_envs(session) == []


def test_create_env_conflict_keeps_the_transaction_usable(session, env):
    with pytest.raises(Conflict):
        env_repo.create_env(session, name="chain", n_states=3, n_actions=1, start=0, goals=[],
                            horizon=5)
    assert [e.name for e in env_repo.list_envs(session)] == ["chain"]
    assert env_repo.get_env(session, "chain").n_states == 10


def test_model_versions(session, env):
    first = model_repo.create_model(session, env, task="a", algorithm="sarsa", gamma=0.9)
    other = model_repo.create_model(session, env, task="b", algorithm="sarsa", gamma=0.9)
    second = model_repo.create_model(session, env, task="a", algorithm="sarsa", gamma=0.9)
    assert (first.version, other.version, second.version) == (1, 1, 2)
    assert first.status == "training" and first.revision == 0
    found = model_repo.get_model(session, second.id)
    assert found is not None and found[0].id == second.id and found[1].name == "chain"
    assert model_repo.get_model(session, 10_000) is None
    assert [m.id for m, _ in model_repo.page_models(session, env="chain", task="a")] == [
        first.id, second.id]


def test_upsert_counts_every_written_row(session, model):
    edges = [(0, 0, 1, 1.0, 0.5, 1), (1, 0, 2, 2.0, None, 2), (1, 1, 3, 3.0, 1.0, 3)]
    assert edge_repo.upsert_edges(session, rows_of(model.id, edges)) == 3
    assert stored(session, model.id) == edges
    # an update of the same (src, action) with the same dst counts as written
    again = [(0, 0, 1, 1.5, 0.75, 4), (1, 1, 3, 3.0, 1.0, 3)]
    assert edge_repo.upsert_edges(session, rows_of(model.id, again)) == 2
    assert stored(session, model.id) == [again[0], edges[1], again[1]]
    assert edge_repo.upsert_edges(session, []) == 0


def test_the_row_upsert_keys_edges_by_their_dst(session, model):
    """The row upsert writes what it is given, keyed by ``(src, action, dst)``: another dst of
    a stored ``(src, action)`` is another successor (the staged write is what refuses it on a
    deterministic env, tests/store/test_staging.py)."""
    edge_repo.upsert_edges(
        session, rows_of(model.id, [(0, 0, 1, 1.0, 0.5, 1), (1, 0, 2, 2.0, 0.0, 1)]))
    batch = [(0, 0, 7, 9.0, 9.0, 9), (1, 0, 2, 2.5, 1.0, 2), (2, 0, 3, 1.0, 1.0, 1)]
    assert edge_repo.upsert_edges(session, rows_of(model.id, batch)) == 3
    assert stored(session, model.id) == [
        (0, 0, 1, 1.0, 0.5, 1),
        (0, 0, 7, 9.0, 9.0, 9),
        (1, 0, 2, 2.5, 1.0, 2),
        (2, 0, 3, 1.0, 1.0, 1),
    ]


def test_staging_merges_with_the_last_line_winning(session, model):
    conn = session.connection()
    staging.open_staging(conn)
    staging.stage_edges(conn, [(1, 0, 0, 1, 1.0, None, 1), (2, 1, 0, 2, 2.0, 0.5, 1),
                            (5, 0, 0, 1, 3.0, 1.5, 4)])
    assert staging.staged_self_contradiction(conn) is None
    assert staging.staged_contradiction(conn, model.id) is None
    staging.merge_staged(conn, model.id)
    got = stored(session, model.id)
    assert got[0][:3] == (0, 0, 1) and got[0][3:] == (3.0, 1.5, 4)  # line 5 beat line 1
    assert got[1] == (1, 0, 2, 2.0, 0.5, 1)
    staging.open_staging(conn)  # empties it
    staging.merge_staged(conn, model.id)
    assert stored(session, model.id) == got


def test_staging_finds_contradictions_with_their_lines(session, model):
    conn = session.connection()
    edge_repo.upsert_edges(session, rows_of(model.id, [(3, 1, 4, 1.0, 0.0, 1)]))
    staging.open_staging(conn)
    staging.stage_edges(conn, [(1, 0, 0, 1, 1.0, None, 1), (4, 3, 1, 4, 1.0, None, 1),
                            (7, 3, 1, 5, 1.0, None, 1), (9, 0, 0, 2, 1.0, None, 1)])
    # within the request: (0, 0) -> 1 on line 1, -> 2 on line 9; (3, 1) -> 4 then 5
    assert staging.staged_self_contradiction(conn) == staging.SelfContradiction(9, 0, 0, 2, 1, 1)
    staging.open_staging(conn)
    staging.stage_edges(conn, [(2, 3, 1, 4, 1.0, None, 1), (6, 3, 1, 9, 1.0, None, 1)])
    found = staging.staged_contradiction(conn, model.id)
    assert found == staging.StoredContradiction(6, 3, 1, 9, 4)


def test_edges_are_per_model(session, env, model):
    other = model_repo.create_model(session, env, task="u", algorithm="external", gamma=0.5)
    edge_repo.upsert_edges(session, rows_of(model.id, [(0, 0, 1, 1.0, 1.0, 1)]))
    assert edge_repo.upsert_edges(session, rows_of(other.id, [(0, 0, 2, 1.0, 1.0, 1)])) == 1
    assert edge_repo.count_edges(session, [model.id, other.id, 10_000]) == {
        model.id: 1, other.id: 1, 10_000: 0}


def test_seal_and_revisions(session, model):
    model_repo.bump_revision(session, model.id)
    model_repo.bump_revision(session, model.id)
    session.refresh(model)
    assert model.revision == 2
    model_repo.seal_model(session, model)
    assert (model.status, model.revision) == ("ready", 3) and model.sealed_at is not None



def as_utc(stamp: datetime) -> datetime:
    """SQLite gives back naive UTC, PostgreSQL an aware timestamp in its session's zone."""
    return stamp.astimezone(UTC) if stamp.tzinfo else stamp.replace(tzinfo=UTC)


def test_created_at_is_as_fine_as_sealed_at(session, env):
    first = model_repo.create_model(session, env, task="a", algorithm="sarsa", gamma=0.9)
    second = model_repo.create_model(session, env, task="a", algorithm="sarsa", gamma=0.9)
    model_repo.seal_model(session, first)
    session.expire_all()  # what the database stored, not what the session remembers
    # one transaction, well within a second: a stamp in whole seconds, or the transaction's
    # start, would tie
    assert as_utc(env.created_at) < as_utc(first.created_at) < as_utc(second.created_at)
    assert as_utc(first.created_at) <= as_utc(first.sealed_at)


# The graph of the load tests: 0 -> 1 -> 2 -> 9 and 1 -> 3 (both actions); 2 -> 2 (a loop);
# 5 -> 6 -> 9 and 7 -> 5, which start 0 never reaches.
GRAPH = [
    (0, 0, 1, 1.0, 1.0, 3),
    (1, 0, 2, 2.0, None, 2),
    (1, 1, 3, 3.0, -1.0, 1),
    (2, 0, 9, 4.0, 10.0, 2),
    (2, 1, 2, 5.0, 0.0, 1),
    (5, 0, 6, 6.0, 1.0, 1),
    (6, 0, 9, 7.0, 1.0, 1),
    (7, 1, 5, 8.0, 2.0, 1),
]


def as_rows(edges):
    return list(zip(edges.src.tolist(), edges.action.tolist(), edges.dst.tolist(),
                    edges.q.tolist(), edges.reward.tolist(), edges.visits.tolist(), strict=True))


def same(rows, expected):
    """Rows equal, NaN where a reward is NULL."""
    assert len(rows) == len(expected)
    for got, want in zip(rows, expected, strict=True):
        assert got[:4] == want[:4] and got[5] == want[5]
        assert (math.isnan(got[4]) and want[4] is None) or got[4] == want[4]


@pytest.fixture
def graph(session, model):
    edge_repo.upsert_edges(session, rows_of(model.id, reversed(GRAPH)))
    return model


def test_load_whole_model(session, graph):
    edges = edge_repo.load_edges(session, graph.id, graph.gamma)
    same(as_rows(edges), GRAPH)  # every edge, ordered by (src, action)
    assert edges.gamma == 0.5
    assert edges.src.dtype == np.int64 and edges.q.dtype == np.float64


def test_null_reward_comes_back_as_nan(session, graph):
    edges = edge_repo.load_edges(session, graph.id, graph.gamma)
    assert np.isnan(edges.reward).tolist() == [r[4] is None for r in GRAPH]
    assert not np.isinf(edges.reward).any()


@pytest.mark.parametrize(
    ("start", "srcs"),
    [
        (0, [0, 1, 1, 2, 2]),  # not 3 (no out-edges), not 5..7
        (1, [1, 1, 2, 2]),
        (2, [2, 2]),  # the self-loop does not recurse forever
        (7, [5, 6, 7]),
        (9, []),  # a goal with no out-edges
        (8, []),  # a state with no edges at all
    ],
)
def test_load_reachable_from_a_start(session, graph, start, srcs):
    edges = edge_repo.load_edges(session, graph.id, graph.gamma, start=start)
    rows = as_rows(edges)
    assert [r[0] for r in rows] == srcs
    same(rows, [e for e in GRAPH if e[0] in set(srcs)])


def test_load_reachable_ignores_other_models(session, env, graph):
    """Another model's edge out of a reachable state must not widen the reach."""
    other = model_repo.create_model(session, env, task="u", algorithm="external", gamma=0.5)
    edge_repo.upsert_edges(session, rows_of(other.id, [(3, 0, 5, 1.0, 1.0, 1)]))
    rows = as_rows(edge_repo.load_edges(session, graph.id, graph.gamma, start=0))
    assert [r[0] for r in rows] == [0, 1, 1, 2, 2]
    assert as_rows(edge_repo.load_edges(session, other.id, 0.5, start=0)) == []


def test_load_empty_model(session, model):
    edges = edge_repo.load_edges(session, model.id, model.gamma)
    assert len(edges) == 0 and edges.src.dtype == np.int64
    assert len(edge_repo.load_edges(session, model.id, model.gamma, start=0)) == 0
