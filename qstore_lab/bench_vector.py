"""``qstore bench vector``: one k-component model against k one-reward models of the same
edges — bytes per edge stored, and ingest speed over HTTP — on SQLite and PostgreSQL.

Both layouts hold the same information: each edge's ``dst``, its visit count and its k
rewards (no q). Sizes are of the edge table with its indexes once the layout is stored alone
and compacted (SQLite ``VACUUM``, then the pages ``dbstat`` counts for ``edges`` and its two
indexes; PostgreSQL ``VACUUM FULL edges``, then ``pg_total_relation_size`` summed over its
partitions: heap, indexes and TOAST), so both are measured as densely packed as the store can
hold them. Rewards are random floats (SQLite stores a REAL with no fractional part as a small
integer, so integer rewards are measured too).
"""

from __future__ import annotations

import sqlite3
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.contract.models import ModelCreate
from app.envs.kinds.grid.model import make_grid
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.sdk.worker import env_create
from app.service.store.db import upgrade
from qstore_lab import bench_postgres

KS = (2, 6)
REWARDS = ("float", "integer")
BATCH = 20_000
"""Lines a request, as a worker sends them."""
EDGE_RELATIONS = ("edges", "ix_edges_src_dst_model", "ix_edges_dst_model")


def ndjson(src: NDArray[np.int64], action: NDArray[np.int64], dst: NDArray[np.int64],
           reward: NDArray[np.float64], visits: NDArray[np.int64]) -> list[bytes]:
    """Request bodies of ``BATCH`` lines without q: ``reward`` is ``[n]`` (one reward) or
    ``[n, k]`` (a vector model's)."""
    rewards = reward.tolist()
    lines = [
        f'{{"src":{s},"action":{a},"dst":{d},"reward":{r!r},"visits":{v}}}\n'
        for s, a, d, r, v in zip(src.tolist(), action.tolist(), dst.tolist(), rewards,
                                 visits.tolist(), strict=True)
    ]
    return ["".join(lines[i:i + BATCH]).encode() for i in range(0, len(lines), BATCH)]


def _rewards(n: int, k: int, kind: str, seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    if kind == "integer":
        return rng.integers(-10, 11, size=(n, k)).astype(np.float64)
    return rng.normal(size=(n, k))


def _sqlite_bytes(path: Path) -> int:
    con = sqlite3.connect(path, isolation_level=None)
    try:
        con.execute("VACUUM")
        marks = ", ".join("?" * len(EDGE_RELATIONS))
        return int(con.execute(f"SELECT SUM(pgsize) FROM dbstat WHERE name IN ({marks})",
                               EDGE_RELATIONS).fetchone()[0] or 0)
    finally:
        con.close()


def _postgres_bytes(url: str) -> int:
    import psycopg

    with psycopg.connect(bench_postgres.libpq(url), autocommit=True) as pg:
        pg.execute("VACUUM FULL edges")
        # a partitioned table has no storage of its own: its partitions hold it all
        row = pg.execute("SELECT SUM(pg_total_relation_size(relid))"
                         " FROM pg_partition_tree('edges')").fetchone()
        return int(row[0]) if row and row[0] is not None else 0


def _upload(client: Client, env: str, task: str, bodies: list[bytes],
            components: list[str] | None) -> tuple[int, float]:
    model = client.create_model(env, ModelCreate(task=task, algorithm="external", gamma=1.0,
                                                 components=components))
    t0 = time.perf_counter()
    for body in bodies:
        client.post_edges(model["id"], body)
    return int(model["id"]), time.perf_counter() - t0


def measure(client: Client, env: str, size: int, k: int, kind: str,
            stored_bytes: Any) -> dict[str, Any]:
    """Store the vector layout alone, measure it, drop it; then the k scalar models."""
    mdp = make_grid(size)
    src, action = np.nonzero(mdp.next_state >= 0)
    src, action = src.astype(np.int64), action.astype(np.int64)
    dst = mdp.next_state[src, action].astype(np.int64)
    visits = np.ones(len(src), dtype=np.int64)
    n = len(src)
    reward = _rewards(n, k, kind, seed=k)
    names = [f"r{i}" for i in range(k)]
    vector_bodies = ndjson(src, action, dst, reward, visits)
    scalar_bodies = [ndjson(src, action, dst, reward[:, i], visits) for i in range(k)]

    vector_id, vector_s = _upload(client, env, f"vector-{k}", vector_bodies, names)
    vector_bytes = stored_bytes()
    client.delete_model(vector_id)
    scalar_ids, scalar_s = [], 0.0
    for i, bodies in enumerate(scalar_bodies):
        model_id, seconds = _upload(client, env, f"scalar-{k}-{i}", bodies, None)
        scalar_ids.append(model_id)
        scalar_s += seconds
    scalar_bytes = stored_bytes()
    for model_id in scalar_ids:
        client.delete_model(model_id)
    return {
        "k": k,
        "rewards": kind,
        "edges": n,
        "vector_bytes_per_edge": vector_bytes / n,
        "scalar_models_bytes_per_edge": scalar_bytes / n,
        "vector_vs_scalar_models": vector_bytes / scalar_bytes,
        "vector_ingest_edges_per_s": n / vector_s,
        "scalar_ingest_edges_per_s": k * n / scalar_s,
        "vector_upload_vs_k_uploads": vector_s / scalar_s,
    }


@contextmanager
def _sqlite_store() -> Iterator[tuple[str, Any]]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "vector.db"
        url = f"sqlite:///{path}"
        upgrade(url)
        yield url, lambda: _sqlite_bytes(path)


@contextmanager
def _postgres_store() -> Iterator[tuple[str, Any]]:
    with bench_postgres.scratch_database() as url:
        yield url, lambda: _postgres_bytes(url)


def bench_vector(size: int, postgres: bool) -> list[dict[str, Any]]:
    """Every k of :data:`KS` and reward kind of :data:`REWARDS`, on SQLite (and PostgreSQL)."""
    rows = []
    stores = [("sqlite", _sqlite_store)] + ([("postgresql", _postgres_store)] if postgres else [])
    for database, store in stores:
        with store() as (url, stored_bytes), running_server(url) as base, Client(base) as client:
            mdp = make_grid(size)
            client.ensure_env(env_create(mdp))
            for k in KS:
                for kind in REWARDS:
                    print(f"  {database}: k = {k}, {kind} rewards ...", flush=True)
                    rows.append({"database": database,
                                 **measure(client, mdp.name, size, k, kind, stored_bytes)})
    return rows
