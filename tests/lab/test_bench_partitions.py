"""``qstore bench partitions`` as a smoke test: its two layouts are what they say (the newest
schema's hash partitions, and the plain table it is measured against), and a round runs on
each."""

from __future__ import annotations

import pytest
from sqlalchemy import text

from app.service.store.db import make_engine
from qstore_lab import bench_partitions


def partitions(url: str) -> int:
    engine = make_engine(url)
    with engine.connect() as con:
        n = con.execute(text("SELECT count(*) FROM pg_inherits"
                             " WHERE inhparent = 'edges'::regclass")).scalar_one()
    engine.dispose()
    return int(n)


def test_both_layouts_store_seal_and_load(databases) -> None:
    if databases.kind != "postgresql":
        pytest.skip("PostgreSQL only: SQLite has no partitions")
    rows = {}
    for partitioned in (True, False):
        with bench_partitions.layout(partitioned) as url:
            assert partitions(url) == (bench_partitions.PARTITIONS if partitioned else 0)
            rows[partitioned] = bench_partitions.one_round(url, 2_000, 0)
    for row in rows.values():
        assert set(row) == {"ingest_rows_per_s", "copy_rows_per_s", "seal_s",
                            "cold_load_snapshots_s", "cold_load_edge_table_s"}
        assert all(v > 0 for v in row.values())
