"""A stochastic env's edges in the store, on SQLite and PostgreSQL: ingested through the one
staged-write path, loaded whole and by the reachable walk, and sealed into a snapshot — every
successor of each ``(s, a)`` with its count, sorted by ``(src, action, dst)``."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from sqlalchemy import Engine, event
from sqlalchemy.orm import Session

from app.core.graph import ModelEdges
from app.core.graph_stochastic import StochasticGraph
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import snapshots, staging
from app.service.store.ingest import BadLine, ingest
from app.service.store.subgraph import load_graph, load_terms
from app.service.store.tables import Env

N_STATES = 8
# (src, action, dst, reward, visits): 0 slips to 1, 2 or 3 under action 0; 4 and 5 are reached
# only through 2's and 3's outcomes; 6 → 7 is off every path from 0
EDGES = [(0, 0, 3, 0.5, 1), (0, 0, 1, 1.0, 6), (0, 0, 2, -1.0, 3), (0, 1, 1, 0.0, 2),
         (1, 0, 7, 9.0, 4), (2, 1, 4, 2.0, 1), (2, 1, 7, 3.0, 2), (3, 0, 5, 1.0, 1),
         (4, 0, 7, 0.0, 1), (5, 1, 7, 0.0, 3), (6, 0, 7, 5.0, 1)]
SORTED = sorted(EDGES)


def body(edges, vector: bool = False) -> io.BytesIO:
    lines = [{"src": s, "action": a, "dst": d, "visits": v,
              **({"reward": [r, -v]} if vector else {"reward": r, "q": r / 2})}
             for s, a, d, r, v in edges]
    return io.BytesIO(b"".join(json.dumps(line).encode() + b"\n" for line in lines))


def new_model(engine: Engine, name: str, components=None) -> tuple[Env, int]:
    with Session(engine, expire_on_commit=False) as session:
        env = env_repo.create_env(session, name=name, n_states=N_STATES, n_actions=2, start=0,
                                  goals=[7], horizon=10, dynamics="stochastic")
        model = model_repo.create_model(session, env, task="t", algorithm="external",
                                        gamma=0.5, components=components)
        session.commit()
        return env, model.id


def seal(engine: Engine, model_id: int) -> model_repo.ModelRef:
    with Session(engine) as session:
        found = model_repo.get_model(session, model_id)
        assert found is not None
        model_repo.seal_model(session, found[0])
        session.commit()
    assert snapshots.store(engine, model_id)
    with Session(engine) as session:
        return model_repo.get_model_refs(session, [model_id])[model_id]


def same_edges(got: ModelEdges, want: ModelEdges) -> None:
    for name in snapshots.COLUMNS:
        assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
    assert got.stochastic == want.stochastic
    assert got.components == want.components


def triples(edges: ModelEdges) -> list[tuple[int, int, int]]:
    return list(zip(edges.src.tolist(), edges.action.tolist(), edges.dst.tolist(), strict=True))


def test_every_successor_round_trips_through_ingest_load_and_snapshot(engine):
    _env, model_id = new_model(engine, "slip")
    # three batches a request: successors of one (s, a) staged in different batches
    assert ingest(engine, model_id, body(EDGES), batch_lines=4) == len(EDGES)
    assert ingest(engine, model_id, body(EDGES), batch_lines=4) == len(EDGES)  # idempotent
    with Session(engine) as session:
        ref = model_repo.get_model_refs(session, [model_id])[model_id]
        assert ref.stochastic
        table = edge_repo.load_edges(session, model_id, 0.5, meta=ref.meta, stochastic=True)
    assert table.stochastic and len(table) == len(EDGES)
    assert triples(table) == [e[:3] for e in SORTED]
    assert table.visits.tolist() == [e[4] for e in SORTED]
    assert table.reward.tolist() == [e[3] for e in SORTED]
    assert table.q.tolist() == [e[3] / 2 for e in SORTED]
    ref = seal(engine, model_id)
    with Session(engine) as session:
        snapshot = snapshots.read(session, ref)
        assert snapshot is not None
        same_edges(snapshot, table)
        loaded, from_snapshot = snapshots.load(session, ref)
        assert from_snapshot
        same_edges(loaded, table)


def test_the_reachable_walk_follows_every_successor(engine):
    env, model_id = new_model(engine, "walk")
    ingest(engine, model_id, body(EDGES), batch_lines=100)
    ref = seal(engine, model_id)
    with Session(engine) as session:
        # from a start that is not the env's: the recursive query, not the snapshot
        from_two = edge_repo.load_edges(session, model_id, 0.5, start=2, stochastic=True)
        assert from_two.stochastic
        assert triples(from_two) == [(2, 1, 4), (2, 1, 7), (4, 0, 7)]
        from_zero = edge_repo.load_edges(session, model_id, 0.5, start=0, stochastic=True)
        # 4 and 5 only through the second and third outcomes of (0, 0); 6 never
        assert triples(from_zero) == [e[:3] for e in SORTED if e[0] != 6]
        # a compose from another start loads the snapshot whole; its graph keeps what the
        # recursive query reaches
        (term,) = load_terms(session, env, [ref], 2)
        assert term.stochastic and len(term) == len(EDGES)
        graph = load_graph(session, env, [ref], 2)
        assert isinstance(graph, StochasticGraph)
        choices = np.arange(graph.n_choices)
        reached = set(zip(graph.states[graph.src_of(choices)].tolist(),
                          graph.action[choices].tolist(), strict=True))
        assert reached == {(s, a) for s, a, _ in triples(from_two)}
        (whole,) = load_terms(session, env, [ref], 0)
        assert whole.stochastic and len(whole) == len(EDGES)


def test_a_vector_model_snapshot_equals_its_edge_table(engine):
    _env, model_id = new_model(engine, "vslip", components=["gold", "time"])
    ingest(engine, model_id, body(EDGES, vector=True), batch_lines=5)
    ref = seal(engine, model_id)
    with Session(engine) as session:
        table = edge_repo.load_edges(session, model_id, 0.5, meta=ref.meta,
                                     components=("gold", "time"), stochastic=True)
        snapshot = snapshots.read(session, ref)
    assert snapshot is not None
    same_edges(snapshot, table)
    assert table.reward.shape == (2, len(EDGES))
    assert table.reward[1].tolist() == [-e[4] for e in SORTED]
    assert table.component("time").stochastic


def test_the_graph_build_gets_every_successor_with_its_count(engine):
    env, model_id = new_model(engine, "build")
    ingest(engine, model_id, body(EDGES), batch_lines=100)
    ref = seal(engine, model_id)
    with Session(engine) as session:
        graph = load_graph(session, env, [ref], 0)
    assert isinstance(graph, StochasticGraph)
    # every (s, a, s') reachable from 0, with its count, by env ids
    got = sorted((int(graph.states[s]), int(graph.action[c]), int(graph.states[graph.dst[o]]),
                  int(graph.count[o]))
                 for s in range(graph.n_states)
                 for c in range(graph.indptr[s], graph.indptr[s + 1])
                 for o in range(graph.outptr[c], graph.outptr[c + 1]))
    assert got == [(s, a, d, v) for s, a, d, _, v in SORTED if s != 6]


def test_a_decreasing_count_in_a_later_request_changes_nothing(engine):
    _env, model_id = new_model(engine, "down")
    ingest(engine, model_id, body(EDGES), batch_lines=100)
    lower = [(0, 0, 2, -1.0, 4), (0, 0, 1, 1.0, 5)]  # the second: 5 < 6
    with pytest.raises(BadLine) as bad:
        ingest(engine, model_id, body(lower), batch_lines=1)
    assert bad.value.extra == {"line": 2, "field": "visits"}
    with Session(engine) as session:
        table = edge_repo.load_edges(session, model_id, 0.5, stochastic=True)
    assert table.visits.tolist() == [e[4] for e in SORTED]


def test_a_deterministic_model_loads_as_before(engine):
    with Session(engine, expire_on_commit=False) as session:
        env = env_repo.create_env(session, name="det", n_states=N_STATES, n_actions=2, start=0,
                                  goals=[7], horizon=10)
        model_id = model_repo.create_model(session, env, task="t", algorithm="external",
                                           gamma=0.5).id
        session.commit()
    one_each = [(0, 0, 1, 1.0, 1), (0, 1, 2, 1.0, 0), (1, 0, 7, 1.0, 2), (2, 1, 7, 1.0, 0)]
    ingest(engine, model_id, body(one_each), batch_lines=100)
    ref = seal(engine, model_id)
    assert not ref.stochastic
    with Session(engine) as session:
        (term,) = load_terms(session, env, [ref], 0)
        graph = load_graph(session, env, [ref], 0)
    assert not term.stochastic and triples(term) == [e[:3] for e in one_each]
    assert graph.n_edges == 4


def test_the_key_and_indexes_serve_every_query_of_the_edges(engine):
    """On SQLite (whose plans do not depend on statistics): loading, walking, paging, the
    merge's probe and the refusals' finders each search the key or an index; none scans the
    edges or sorts what the key orders already."""
    if engine.dialect.name != "sqlite":
        pytest.skip("SQLite's plans; PostgreSQL's are cost-based")
    _env, model_id = new_model(engine, "plans")
    ingest(engine, model_id, body(EDGES), batch_lines=100)
    seen: list[tuple[str, tuple]] = []

    def keep(conn, cursor, sql, params, context, executemany):
        if sql.lstrip().upper().startswith(("SELECT", "INSERT INTO EDGES")):
            seen.append((sql, params))

    null = {"q": "IFNULL(e.q, 1e999)", "reward": "IFNULL(e.reward, 1e999)"}
    with engine.connect() as conn:
        staging.open_staging(conn)
        staging.stage_edges(conn, [(1, 0, 0, 1, 1.0, 1.0, 7), (2, 2, 1, 4, 1.0, 1.0, 1)])
        event.listen(conn, "before_cursor_execute", keep)
        staging.merge_staged(conn, model_id, False)
        staging.staged_contradiction(conn, model_id)
        staging.staged_count_decrease(conn, model_id)
        event.remove(conn, "before_cursor_execute", keep)
        # pages, like loads, run on the driver's cursor: their SQL as it would run
        seen += [edge_repo.page_query("?", model_id, False, after=(0, 0, 1), limit=2),
                 edge_repo.page_query("?", model_id, True, dst=7, limit=2),
                 (edge_repo._WHOLE_MODEL.format(p="?", **null), (model_id,)),
                 (edge_repo._REACHABLE.format(p="?", **null), (0, model_id, model_id))]
        plans = {sql: [r[-1] for r in conn.exec_driver_sql("EXPLAIN QUERY PLAN " + sql,
                                                            params).all()]
                 for sql, params in seen}
        conn.rollback()
    assert len(plans) == 7
    for sql, plan in plans.items():
        on_edges = [step for step in plan if " e " in f" {step} " or "edges" in step]
        assert on_edges and all("PRIMARY KEY" in step or "ix_edges_dst_model" in step
                                for step in on_edges), (sql, plan)
        assert not any(step.startswith("SCAN e") or step.startswith("SCAN edges")
                       for step in plan), (sql, plan)
        if "qstore_staging" in sql:  # each staged row probes the key, not the other way
            assert plan[0] == "SCAN s" and all("src=?" in step for step in on_edges), (sql, plan)
        else:  # loads and pages come in the key's order
            assert not any("TEMP B-TREE" in step for step in plan), (sql, plan)
