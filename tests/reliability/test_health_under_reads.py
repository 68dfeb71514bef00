"""``/health`` while 64 clients page a large model's edges (issue 18), on a real server on
loopback, on SQLite and on PostgreSQL: the load of ``scripts/health_under_reads.py``, shorter.

What must hold whatever else the machine runs: every probe answered 200, every page read 200
(no 5xx, no dropped connection), and the probes' p99 within :data:`P99_BOUND_S`. The issue's
target, p99 ≤ 100 ms, is what the benchmark measures (docs/operating.md); this bound is
looser because the suite shares a 2-core host with other runs (there the fixed server's p99
was 0.15–0.75 s at load averages of 9–23). It still tells the fixed server from the one
before, whose probe waited behind the 40 threads building pages: p99 1.6–2.1 s in the same
rounds, 9.4 s in the first measurement.
"""

from __future__ import annotations

import pytest

from qstore_lab.health_load import run_load, seed_chain
from tests.helpers import ServerProcess

pytestmark = pytest.mark.slow

N_EDGES = 30_000
READERS = 64
SECONDS = 8.0
PROBE_EVERY = 0.05
P99_BOUND_S = 1.0


def test_health_answers_while_64_clients_page_a_large_model(databases):
    with ServerProcess(databases.new("health-under-reads")) as srv:
        model = seed_chain(srv.base_url, N_EDGES)
        r = run_load(srv.base_url, model, READERS, reader_processes=4, seconds=SECONDS,
                     probe_every=PROBE_EVERY)
    summary = r.row()
    assert set(r.probe_statuses) == {200}, summary
    assert set(r.read_statuses) == {200}, summary
    # the readers got through the model many times over: the load was real
    assert r.read_statuses[200] >= 2 * N_EDGES // 10_000, summary
    assert r.probe_ms(0.99) <= P99_BOUND_S * 1000, summary
