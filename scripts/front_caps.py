"""``POST /front`` before and after issue 18's front caps, in one run (issue 18).

Starts two ``qstore serve`` on SQLite on 127.0.0.1, one of the code in ``BEFORE`` and one of
``AFTER`` (each a source tree: ``git archive <commit> app qstore_lab tests migrations
alembic.ini pyproject.toml | tar -x -C /tmp/before``), posts each shape to both, and times
``POST /front`` (``pareto`` and ``convex``) from the request to its answer, requests
alternating between the servers, 3 repeats each on a freshly posted env (no graph or CCS cache
warm). Prints one JSON row a shape and kind — both answers, the medians and their ratio — and
writes them with the command to ``OUT``::

    flock /tmp/qstore-bench.lock env PYTHONPATH=$PWD python scripts/front_caps.py \\
        /tmp/before $PWD bench/results/front_caps.json
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np

from tests.helpers import ServerProcess
from tests.shapes import Shape, cyclic_chain, post_shape, tree

CASES: list[tuple[str, Callable[[], Shape]]] = [
    ("chain-41-m3", lambda: cyclic_chain(np.random.default_rng(0), 3)),
    ("chain-301-m8", lambda: cyclic_chain(np.random.default_rng(0), 8, length=300)),
    ("chain-41-m2", lambda: cyclic_chain(np.random.default_rng(0), 2)),
    ("tree-8x4-m2", lambda: tree(np.random.default_rng(0), 2, 8, 4)),
    ("tree-4x5-m3", lambda: tree(np.random.default_rng(0), 3, 4, 5)),
]
REPEATS = 3


class At(ServerProcess):
    """A server of the code in ``root`` (``python -m`` puts its working directory first)."""

    def __init__(self, root: str) -> None:
        super().__init__(f"sqlite:///{tempfile.mkdtemp()}/q.db", env={"PYTHONPATH": root})
        self.root = root

    def start(self, timeout: float = 300.0) -> ServerProcess:
        cwd = os.getcwd()
        os.chdir(self.root)
        try:
            return super().start(timeout)
        finally:
            os.chdir(cwd)


def main(before: str, after: str, out: str) -> None:
    rows = []
    with At(before) as old, At(after) as new:
        clients = {"before": httpx.Client(base_url=old.base_url, timeout=900),
                   "after": httpx.Client(base_url=new.base_url, timeout=900)}
        for label, make in CASES:
            for kind in ("pareto", "convex"):
                times: dict[str, list[float]] = {code: [] for code in clients}
                answers: dict[str, tuple[int, object]] = {}
                for _ in range(REPEATS):
                    for code, http in clients.items():
                        env, terms = post_shape(http, make(), vector=True)
                        t0 = time.perf_counter()
                        r = http.post("/front", json={"env": env, "terms": terms, "kind": kind})
                        times[code].append(time.perf_counter() - t0)
                        body = r.json()
                        answers[code] = (r.status_code, len(body["points"])
                                         if r.status_code == 200 else body.get("limit"))
                medians = {code: statistics.median(ts) for code, ts in times.items()}
                row = {"shape": label, "kind": kind,
                       **{f"{code}_answer": answers[code] for code in clients},
                       **{f"{code}_median_s": round(m, 3) for code, m in medians.items()},
                       "after_over_before": round(medians["after"] / medians["before"], 3)}
                rows.append(row)
                print(json.dumps(row), flush=True)
        for http in clients.values():
            http.close()
    Path(out).write_text(json.dumps({
        "command": "flock /tmp/qstore-bench.lock env PYTHONPATH=$PWD python "
                   "scripts/front_caps.py " + " ".join(sys.argv[1:]),
        "load_average": os.getloadavg(), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:4])
