"""``/health`` latency while 64 clients page a large model's edges (issue 18).

Starts a ``qstore serve`` on SQLite on 127.0.0.1, stores one model of 30 000 edges, runs 64
client threads paging ``GET /models/{id}/edges?limit=10000`` for 12 s while one more probes
``/health`` every 50 ms, and prints the probes' p50/p99 and the page reads' statuses. Server
settings are passed as ``NAME=value`` arguments::

    PYTHONPATH=$PWD python scripts/health_under_reads.py QSTORE_WORKER_THREADS=4
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import httpx

from tests.helpers import ServerProcess

N_EDGES, READERS, SECONDS, PROBE_EVERY = 30_000, 64, 12.0, 0.05


def main(argv: list[str]) -> None:
    env = dict(a.split("=", 1) for a in argv)
    with tempfile.TemporaryDirectory() as tmp, \
            ServerProcess(f"sqlite:///{Path(tmp) / 'qstore.db'}", env=env) as srv:
        with httpx.Client(base_url=srv.base_url, timeout=60) as http:
            http.post("/envs", json={"name": "chain", "n_states": N_EDGES + 1,
                                     "n_actions": 1}).raise_for_status()
            model = http.post("/envs/chain/models", json={
                "task": "t", "algorithm": "external", "gamma": 0.9}).json()["id"]
            body = b"".join(json.dumps({"src": s, "action": 0, "dst": s + 1, "q": 1.0,
                                        "reward": 0.5}).encode() + b"\n"
                            for s in range(N_EDGES))
            http.post(f"/models/{model}/edges", content=body,
                      headers={"content-type": "application/x-ndjson"}).raise_for_status()
        stop = threading.Event()
        statuses: Counter[int] = Counter()
        times: list[float] = []

        def read() -> None:
            with httpx.Client(base_url=srv.base_url, timeout=60) as c:
                cursor: str | None = None
                while not stop.is_set():
                    params: dict[str, str | int] = {"limit": 10_000}
                    if cursor:
                        params["cursor"] = cursor
                    r = c.get(f"/models/{model}/edges", params=params)
                    statuses[r.status_code] += 1
                    cursor = r.json().get("next_cursor") if r.status_code == 200 else None

        def probe() -> None:
            with httpx.Client(base_url=srv.base_url, timeout=60) as c:
                while not stop.is_set():
                    t0 = time.monotonic()
                    assert c.get("/health").status_code == 200
                    times.append(time.monotonic() - t0)
                    time.sleep(PROBE_EVERY)

        threads = [threading.Thread(target=read) for _ in range(READERS)]
        threads.append(threading.Thread(target=probe))
        for t in threads:
            t.start()
        time.sleep(SECONDS)
        stop.set()
        for t in threads:
            t.join(60)
    times.sort()

    def ms(q: float) -> float:
        return times[min(len(times) - 1, int(q * len(times)))] * 1000

    print(f"{env} probes={len(times)} p50={ms(0.5):.1f} ms p99={ms(0.99):.1f} ms "
          f"max={times[-1] * 1000:.0f} ms reads={dict(statuses)} load={os.getloadavg()}")


if __name__ == "__main__":
    main(sys.argv[1:])
