"""``/health`` latency while 64 clients page a large model's edges (issue 18).

Starts a ``qstore serve`` on 127.0.0.1 (SQLite in a temporary directory, or with
``--database postgresql`` a scratch database on the server ``QSTORE_TEST_POSTGRES_URL`` names,
dropped after), stores one model of 30 000 edges, runs 64 client
threads (in 4 processes) paging ``GET /models/{id}/edges?limit=10000`` for 12 s while a process
of its own probes ``/health`` every 50 ms (:mod:`qstore_lab.health_load`), and prints the
probes' p50/p99/max and the page reads' statuses. Server settings are passed as
``NAME=value`` arguments::

    PYTHONPATH=$PWD python scripts/health_under_reads.py QSTORE_WORKER_THREADS=4
    PYTHONPATH=$PWD python scripts/health_under_reads.py --database postgresql
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from qstore_lab.health_load import run_load, seed_chain
from tests.databases import KINDS, Databases
from tests.helpers import ServerProcess

N_EDGES, READERS, READER_PROCESSES, SECONDS, PROBE_EVERY = 30_000, 64, 4, 12.0, 0.05


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("settings", nargs="*", metavar="NAME=value")
    parser.add_argument("--database", choices=KINDS, default="sqlite")
    parser.add_argument("--workers", type=int, default=1, help="server processes")
    parser.add_argument("--out", type=Path, metavar="FILE.json",
                        help="append the measurement to this JSON list (bench/results/…)")
    args = parser.parse_args()
    env = dict(a.split("=", 1) for a in args.settings)
    with tempfile.TemporaryDirectory() as tmp:
        databases = Databases(args.database, Path(tmp))
        try:
            with ServerProcess(databases.new(), env=env, workers=args.workers) as srv:
                model = seed_chain(srv.base_url, N_EDGES)
                r = run_load(srv.base_url, model, READERS, READER_PROCESSES, SECONDS,
                             PROBE_EVERY)
        finally:
            databases.close()
    print(f"{env} probes={len(r.probe_times)} p50={r.probe_ms(0.5):.1f} ms "
          f"p99={r.probe_ms(0.99):.1f} ms max={r.probe_times[-1] * 1000:.0f} ms "
          f"reads={dict(r.read_statuses)} reads/s={r.reads_per_s:.1f} "
          f"read_p50={r.read_ms(0.5):.0f} ms probe_statuses={dict(r.probe_statuses)} "
          f"load={r.row()['load']}")
    if args.out:
        doc = json.loads(args.out.read_text()) if args.out.exists() else []
        rows = doc["runs"] if isinstance(doc, dict) else doc  # the results file keeps its header
        rows.append({"database": args.database, "settings": env, "workers": args.workers,
                     "command": " ".join(["scripts/health_under_reads.py", *sys.argv[1:]]),
                     **r.row()})
        args.out.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
