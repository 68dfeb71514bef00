"""Compose latency under load: p50 / p99 at 1, 8 and 32 concurrent clients against a running
``qstore serve``, on the 8×8 grid and a 10^5-state grid, on SQLite and PostgreSQL.

Each client is a thread with its own HTTP connection sending composes back to back; the
latency is each request's wall time as the client sees it. ``warm`` runs hit the server's
graph cache (the steady state: the models are sealed, so their graph never changes); ``cold``
runs disable the cache, so that every compose loads its subgraph from the database.

``health_during_heavy_compose`` is the other side of latency: ``GET /health`` probed every
10 ms while one compose runs whose work estimate is just under ``QSTORE_MAX_SOLVE_WORK``
(the largest the service accepts), against the same probe with nothing else running; and
``two_heavy_composes``: two such composes sent at once against the same two one after the
other, so that the service's compose pool is seen to use both cores.
"""

from __future__ import annotations

import statistics
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from app.envs.kinds.grid.model import make_grid
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.sdk.worker import env_create

CLIENTS = (1, 8, 32)
HEAVY_EDGES = 100_000
"""Edges a term of the four-move grid (cycles) the cap-sized compose runs on."""
PROBE_EVERY_S = 0.01
HEAVY_ROUNDS = 5
"""Rounds of (two heavy composes one after the other, two at once) whose ratios' median is
reported: one round's ratio swings with what else the machine runs meanwhile."""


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
    from app.contract.models import ModelCreate
    from qstore_lab.bench_postgres import bodies_of, grid_edges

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


def store_heavy(client: Client, edges: int) -> dict[str, Any]:
    """A four-move grid of ``edges`` edges a term with its two sealed models, and the compose
    body of the longest horizon ``exact`` accepts on it: backward induction's work (horizon ×
    edges) within ``QSTORE_MAX_SOLVE_WORK``, its table of best edges ((horizon + 1) × states) within
    ``MAX_VALUE_TABLE``, and the horizon itself within ``QSTORE_MAX_HORIZON`` (which binds on a
    small graph, as ``--quick``'s)."""
    from app.contract.envs import EnvCreate
    from app.contract.models import ModelCreate
    from app.service.config import Settings
    from app.solvers.policy_table import MAX_VALUE_TABLE
    from qstore_lab.bench_scale import grid, term

    g = grid("cycles", edges)
    settings = Settings()
    horizon = max(1, min(settings.max_solve_work // len(g["src"]),
                         MAX_VALUE_TABLE // g["n_states"] - 1, settings.max_horizon))
    name = f"heavy-{g['W']}"
    client.ensure_env(EnvCreate(name=name, n_states=g["n_states"], n_actions=g["n_actions"],
                                start=0, goals=[g["n_states"] - 1], horizon=horizon))
    terms = []
    for seed, task in enumerate(("a", "b"), start=1):
        model = client.create_model(name, ModelCreate(task=task, algorithm="external",
                                                      gamma=1.0))
        for part in term(g, seed).chunks(20_000):
            client.post_edges(model["id"], part.to_ndjson())
        client.seal(model["id"])
        terms.append({"model": model["id"], "weight": 1.0})
    return {"env": name, "terms": terms, "solver": "exact", "horizon": horizon}


def probe_health(base_url: str, until: Callable[[], bool]) -> list[float]:
    """``GET /health`` latencies, one request every ``PROBE_EVERY_S`` on its own connection,
    until ``until()`` is true."""
    latencies = []
    with Client(base_url, retries=0) as c:
        c.health()  # the connection is open before the first measured request
        while not until():
            t0 = time.perf_counter()
            c.health()
            latencies.append(time.perf_counter() - t0)
            time.sleep(max(0.0, PROBE_EVERY_S - (time.perf_counter() - t0)))
    return latencies


def health_during_heavy_compose(base_url: str, body: dict[str, Any]) -> dict[str, Any]:
    """``GET /health`` alone and during the compose ``body`` (``store_heavy``'s), in the same
    run.

    The compose is sent once first, so that the measured one finds its graph cached and spends
    its time in the solve (backward induction on a graph with cycles), the part that holds a
    core longest."""
    with Client(base_url, retries=0) as client:
        client.compose(body)
        t_idle = time.perf_counter() + 2.0
        idle = probe_health(base_url, lambda: time.perf_counter() > t_idle)
        done = threading.Event()
        during: list[float] = []
        prober = threading.Thread(
            target=lambda: during.extend(probe_health(base_url, done.is_set)))
        prober.start()
        time.sleep(0.2)  # the prober is up before the compose starts
        t0 = time.perf_counter()
        answer = client.compose(body)
        compose_s = time.perf_counter() - t0
        done.set()
        prober.join()
    ms_idle, ms_during = np.asarray(idle) * 1000, np.asarray(during) * 1000
    return {"edges": answer["stats"]["edges"], "horizon": body["horizon"],
            "work": answer["stats"]["edges"] * body["horizon"], "compose_s": compose_s,
            "probes_idle": len(idle), "probes_during": len(during),
            "health_p50_ms_idle": float(np.percentile(ms_idle, 50)),
            "health_p99_ms_idle": float(np.percentile(ms_idle, 99)),
            "health_p50_ms_during": float(np.percentile(ms_during, 50)),
            "health_p99_ms_during": float(np.percentile(ms_during, 99)),
            "health_max_ms_during": float(ms_during.max())}


def _at_once(clients: tuple[Client, ...], body: dict[str, Any]) -> list[tuple[float, float]]:
    """Each client sends ``body`` from a thread of its own, all released at once: when each
    compose was sent and answered."""
    ready = threading.Barrier(len(clients))
    spans: list[tuple[float, float]] = []

    def send(c: Client) -> None:
        ready.wait()
        t = time.perf_counter()
        c.compose(body)
        spans.append((t, time.perf_counter()))

    threads = [threading.Thread(target=send, args=(c,)) for c in clients]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    if len(spans) != len(clients):
        raise RuntimeError("a compose sent at once failed: see the server's log")
    return spans


def two_heavy_composes(base_url: str, body: dict[str, Any], rounds: int = HEAVY_ROUNDS
                       ) -> dict[str, Any]:
    """Two composes ``body`` (``store_heavy``'s) at once, from two clients on connections of
    their own, against the same two one after the other from one of them: ``rounds`` rounds,
    each one's ratio of the wall time from the first send to the last answer; medians. Each
    client composes once first, so that both find the graph cached and the ratio is the
    solves' (the compose pool, ``QSTORE_COMPOSE_WORKERS``), not one load shared by two."""
    with Client(base_url, retries=0) as first, Client(base_url, retries=0) as second:
        clients = (first, second)
        for c in clients:
            c.compose(body)
        alone: list[float] = []
        at_once: list[float] = []
        ratios: list[float] = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            for _ in range(2):
                t = time.perf_counter()
                first.compose(body)
                alone.append(time.perf_counter() - t)
            sequential = time.perf_counter() - t0
            spans = _at_once(clients, body)
            at_once += [end - start for start, end in spans]
            both = max(end for _, end in spans) - min(start for start, _ in spans)
            ratios.append(both / sequential)
    return {"two_at_once_vs_one_after_other": statistics.median(ratios),
            "two_rounds": ratios, "compose_s_alone": statistics.median(alone),
            "compose_s_at_once": statistics.median(at_once)}


@contextmanager
def sqlite_database() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as tmp:
        yield f"sqlite:///{Path(tmp) / 'latency.db'}"


def both_databases() -> dict[str, Callable[[], AbstractContextManager[str]]]:
    """SQLite, and PostgreSQL when it is reachable (else said)."""
    from qstore_lab import bench_postgres

    databases: dict[str, Callable[[], AbstractContextManager[str]]] = {"sqlite": sqlite_database}
    problem = bench_postgres.unreachable()  # a connection attempt: once
    if problem is None:
        databases["postgresql"] = bench_postgres.scratch_database
    else:
        print(f"  latency: {problem}: PostgreSQL skipped", flush=True)
    return databases


def bench_health(edges: int = HEAVY_EDGES) -> list[dict[str, Any]]:
    """Rows ``{db, …}`` of ``health_during_heavy_compose`` and ``two_heavy_composes`` on
    each database."""
    rows = []
    for db, make in both_databases().items():
        with make() as url, running_server(url) as base, Client(base) as client:
            body = store_heavy(client, edges)
            row = {"db": db, **health_during_heavy_compose(base, body),
                   **two_heavy_composes(base, body)}
            print(f"  {db}: /health p99 {row['health_p99_ms_during']:.1f} ms during a "
                  f"{row['compose_s']:.1f} s compose ({row['health_p99_ms_idle']:.1f} ms idle);"
                  f" two at once / one after the other "
                  f"{row['two_at_once_vs_one_after_other']:.3f}", flush=True)
            rows.append(row)
    return rows


def bench_latency(sizes: tuple[int, ...] = (8, 317), clients: tuple[int, ...] = CLIENTS,
                  requests: dict[int, int] | None = None,
                  databases: dict[str, Callable[[], AbstractContextManager[str]]] | None = None,
                  ) -> list[dict[str, Any]]:
    """Rows ``{db, W, states, edges, cache, clients, requests, p50_ms, p99_ms, composes_per_s}``.

    ``requests`` is the number of composes per grid size, spread over the clients."""
    requests = requests or {8: 3000, 317: 600}
    rows = []
    for db, make in (databases or both_databases()).items():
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
