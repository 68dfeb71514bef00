"""Compose latency under load: p50 / p99 at 1, 8 and 32 concurrent clients against a running
``qstore serve``, on the 8×8 grid and a 10^5-state grid, on SQLite and PostgreSQL.

Each client is a thread with its own HTTP connection sending composes back to back; the
latency is each request's wall time as the client sees it. ``warm`` runs hit the server's
graph cache (the steady state: the models are sealed, so their graph never changes); ``cold``
runs disable the cache, so that every compose loads its subgraph from the database.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from app.client import Client
from app.rl.grid import make_grid
from app.server_process import running_server
from app.worker import env_create

CLIENTS = (1, 8, 32)


def percentiles(latencies: list[float]) -> dict[str, float]:
    ms = np.asarray(latencies) * 1000
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99))}


def load(base_url: str, body: dict[str, Any], clients: int, requests_each: int) -> dict[str, Any]:
    """``clients`` threads, ``requests_each`` composes each; latencies and throughput."""
    latencies: list[float] = []
    lock = threading.Lock()
    start = threading.Barrier(clients + 1)
    errors: list[BaseException] = []

    def client() -> None:
        mine = []
        try:
            with Client(base_url, retries=0) as c:
                c.compose(body)  # the connection is open before the clock starts
                start.wait()
                for _ in range(requests_each):
                    t0 = time.perf_counter()
                    c.compose(body)
                    mine.append(time.perf_counter() - t0)
        except BaseException as exc:  # reported below
            errors.append(exc)
            start.abort()
        with lock:
            latencies.extend(mine)

    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if errors:
        raise errors[0]
    return {"clients": clients, "requests": len(latencies), **percentiles(latencies),
            "composes_per_s": len(latencies) / wall}


def store_grid(client: Client, size: int) -> dict[str, Any]:
    """The grid env and its sealed ``path`` and ``gold`` models (every edge, true rewards);
    the compose body of ``path + gold``."""
    from app.experiments.bench_postgres import bodies_of, grid_edges
    from app.schemas import ModelCreate

    mdp = make_grid(size)
    client.ensure_env(env_create(mdp))
    terms = []
    for seed, task in enumerate(("path", "gold")):
        model = client.create_model(mdp.name, ModelCreate(task=task, algorithm="external",
                                                          gamma=0.99))
        for body in bodies_of(grid_edges(size, task, seed), 20_000):
            client.post_edges(model["id"], body)
        client.seal(model["id"])
        terms.append({"model": model["id"], "weight": 1.0})
    return {"env": mdp.name, "terms": terms}


@contextmanager
def sqlite_database() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as tmp:
        yield f"sqlite:///{Path(tmp) / 'latency.db'}"


def bench_latency(sizes: tuple[int, ...] = (8, 317), clients: tuple[int, ...] = CLIENTS,
                  requests: dict[int, int] | None = None,
                  databases: dict[str, Callable[[], AbstractContextManager[str]]] | None = None,
                  ) -> list[dict[str, Any]]:
    """Rows ``{db, W, states, edges, cache, clients, requests, p50_ms, p99_ms, composes_per_s}``.

    ``requests`` is the number of composes per grid size, spread over the clients."""
    from app.experiments import bench_postgres

    requests = requests or {8: 3000, 317: 600}
    if databases is None:
        databases = {"sqlite": sqlite_database}
        if bench_postgres.unreachable() is None:
            databases["postgresql"] = bench_postgres.scratch_database
        else:
            print(f"  latency: {bench_postgres.unreachable()}: PostgreSQL skipped", flush=True)
    rows = []
    for db, make in databases.items():
        for cache in ("warm", "cold"):
            env = None if cache == "warm" else {"QSTORE_CACHE_MAX_EDGES": "0"}
            with make() as url, running_server(url, env=env) as base, Client(base) as client:
                for size in sizes:
                    body = store_grid(client, size)
                    first = client.compose(body)
                    total = requests.get(size, 600) // (1 if cache == "warm" else 10)
                    for c in clients if cache == "warm" else clients[:2]:
                        result = load(base, body, c, max(total // c, 5))
                        rows.append({"db": db, "W": size, "states": size * size,
                                     "edges": first["stats"]["edges"], "cache": cache,
                                     **result})
                        print(f"  {db} W={size} {cache} {c} clients: "
                              f"p50 {result['p50_ms']:.1f} ms, p99 {result['p99_ms']:.1f} ms",
                              flush=True)
    return rows
