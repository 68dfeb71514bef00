"""``qstore bench partitions``: ``edges`` hash-partitioned by ``model_id`` (PostgreSQL
declarative partitions: the schema since migration 0008) against the same table plain (the
schema before it), on the same rows in one run.

Two scratch databases at the newest schema; in one, ``edges`` is replaced by a plain table with
the same columns, primary key, indexes and foreign key. On each, alternately (so that the
machine's other load falls on both alike), the same models are stored through the store's
ingest path (parse, stage, merge, in 50 000-line requests) and by a raw binary ``COPY``, then
sealed (which writes the snapshot) and composed cold: the snapshots (the compose path) and one
load of the edge table (the path of a model without a snapshot, and of the seal).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import text
from sqlalchemy.orm import Session

from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import snapshots
from app.service.store.db import make_engine, session_factory, write_session
from app.service.store.subgraph import load_terms
from qstore_lab.bench_postgres import scratch_database
from qstore_lab.bench_scale import grid, ingest_path, raw_load, term

PARTITIONS = 8
"""As migration 0008 makes them."""
PLAIN_EDGES = [
    "DROP TABLE edges",  # its partitions go with it
    "CREATE TABLE edges (model_id INTEGER NOT NULL, src BIGINT NOT NULL, action INTEGER NOT NULL,"
    " dst BIGINT NOT NULL, q DOUBLE PRECISION, reward DOUBLE PRECISION, visits BIGINT NOT NULL,"
    " rewards BYTEA, PRIMARY KEY (model_id, src, action, dst),"
    " FOREIGN KEY (model_id) REFERENCES models (id) ON DELETE CASCADE)",
    "CREATE INDEX ix_edges_src_dst_model ON edges (src, dst, model_id)",
    "CREATE INDEX ix_edges_dst_model ON edges (dst, model_id)",
]


@contextmanager
def layout(partitioned: bool) -> Iterator[str]:
    with scratch_database() as url:
        if not partitioned:
            engine = make_engine(url)
            with engine.begin() as conn:
                for sql in PLAIN_EDGES:
                    conn.execute(text(sql))
            engine.dispose()
        yield url


def one_round(url: str, edges: int, round_: int) -> dict[str, float]:
    """Store two models (one by the ingest path, one by raw COPY), seal them, compose cold."""
    engine = make_engine(url)
    g = grid("dag", edges)
    with write_session(session_factory(engine)) as session:
        env = env_repo.create_env(session, name=f"dag-{round_}", n_states=g["n_states"],
                                  n_actions=g["n_actions"], start=0, goals=[g["goal"]],
                                  horizon=g["horizon"])
        ids = [model_repo.create_model(session, env, task=t, algorithm="external", gamma=1.0).id
               for t in ("a", "b")]
    n = len(g["src"])
    ingest_s = ingest_path(engine, ids[0], term(g, 1))
    copy_s = raw_load(url, ids[1], term(g, 2))
    t0 = time.perf_counter()
    for model_id in ids:
        with write_session(session_factory(engine)) as session:
            found = model_repo.get_model(session, model_id)
            assert found is not None
            model_repo.seal_model(session, found[0])
        assert snapshots.store(engine, model_id)
    seal_s = (time.perf_counter() - t0) / 2
    with Session(engine) as session:
        refs = model_repo.get_model_refs(session, ids)
        t0 = time.perf_counter()
        load_terms(session, env, [refs[m] for m in ids], env.start)
        snapshot_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for m in ids:
            edge_repo.load_edges(session, m, 1.0)
        edge_table_s = time.perf_counter() - t0
    engine.dispose()
    return {"ingest_rows_per_s": n / ingest_s, "copy_rows_per_s": n / copy_s, "seal_s": seal_s,
            "cold_load_snapshots_s": snapshot_s, "cold_load_edge_table_s": edge_table_s}


def bench_partitions(edges: int = 1_000_000, rounds: int = 2) -> list[dict[str, Any]]:
    """Median of ``rounds`` rounds per layout, the layouts alternating, in databases that
    keep the earlier rounds' models (so partitions hold other models' rows too)."""
    results: dict[bool, list[dict[str, float]]] = {False: [], True: []}
    with layout(False) as plain, layout(True) as parted:
        for r in range(rounds):
            for partitioned, url in ((False, plain), (True, parted)):
                print(f"partitions: round {r + 1}, {'partitioned' if partitioned else 'plain'}"
                      " ...", flush=True)
                results[partitioned].append(one_round(url, edges, r))
    rows: list[dict[str, Any]] = []
    for partitioned in (False, True):
        rs = results[partitioned]
        rows.append({"layout": f"hash-partitioned ({PARTITIONS})" if partitioned else "plain",
                     "edges_per_model": len(grid("dag", edges)["src"]),
                     **{k: statistics.median(r[k] for r in rs) for k in rs[0]}})
    plain_row, parted_row = rows
    rows.append({"layout": "partitioned / plain", "edges_per_model": plain_row["edges_per_model"],
                 **{k: parted_row[k] / plain_row[k] for k in results[False][0]}})
    return rows
