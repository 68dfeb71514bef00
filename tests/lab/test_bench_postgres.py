"""``qstore bench ingest`` on PostgreSQL: its staging comparison runs on today's staging table."""

from __future__ import annotations

import pytest

from qstore_lab import bench_postgres
from qstore_lab.bench import _grid_edges


def test_staging_by_copy_and_by_executemany_both_run(databases) -> None:
    if databases.kind != "postgresql":
        pytest.skip("PostgreSQL only: the COPY against executemany of bench ingest")
    edges = _grid_edges(6, "path", 0)
    rates = bench_postgres.staging_rates(databases.new("staging"), edges, 20)
    assert set(rates) == {"copy", "executemany"}
    assert all(r > 0 for r in rates.values())
