"""``qstore bench latency``'s probe of ``GET /health`` during the largest compose the service
accepts, and its two such composes at once, as a smoke test at a small size against a real
server on SQLite."""

from __future__ import annotations

import pytest

from app.sdk.client import ApiError, Client
from app.sdk.server_process import running_server
from app.service.config import Settings
from qstore_lab import bench_latency


def test_health_is_probed_during_a_compose_and_the_horizon_is_the_largest_accepted() -> None:
    with (bench_latency.sqlite_database() as url, running_server(url) as base,
          Client(base, retries=0) as client):
        body = bench_latency.store_heavy(client, 2_000)
        with pytest.raises(ApiError) as refused:
            client.compose({**body, "horizon": body["horizon"] + 1})
        # the bench's own horizon takes seconds here; a shorter one exercises the same probe
        row = bench_latency.health_during_heavy_compose(base, {**body, "horizon": 200})
        two = bench_latency.two_heavy_composes(base, {**body, "horizon": 200}, rounds=2)
    assert refused.value.status == 422 and "horizon" in str(refused.value)
    assert body["horizon"] <= Settings().max_horizon  # what bench latency --quick sends
    assert row["horizon"] == 200 and row["work"] == row["edges"] * 200 > 0
    assert row["probes_idle"] > 10 and row["probes_during"] >= 1
    for key in ("health_p50_ms_idle", "health_p99_ms_idle", "health_p50_ms_during",
                "health_p99_ms_during", "health_max_ms_during", "compose_s"):
        assert row[key] > 0, key
    assert len(two["two_rounds"]) == 2 and two["two_at_once_vs_one_after_other"] > 0
    assert two["compose_s_at_once"] > 0 and two["compose_s_alone"] > 0
