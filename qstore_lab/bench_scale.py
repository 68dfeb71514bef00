"""``qstore bench scale``: two terms of 10⁴ … 10⁷ edges each, on SQLite and PostgreSQL, a
right/down grid (a DAG) and a four-move grid (cycles everywhere).

For every database, shape and size, in a fresh database and in fresh processes (so that each
peak RSS is that step's own):

- *ingest* (up to 2·10⁶ edges a term, in a database of its own): one worker posting one
  term's edges in a random order over HTTP to a server on loopback, in requests of 20 000 and
  of 50 000 lines, beside a raw load of the same rows in the same transactions (SQLite
  ``executemany``, PostgreSQL binary ``COPY``) into the same emptied indexed table;
- *prepare*: both terms loaded raw, each sealed, its snapshot written (the seal), beside one
  plain fetch of its rows;
- *compose*: a cold compose split into load (the snapshots) / build / solve (``exact``), its
  peak RSS over the process's own baseline, a warm compose (the service's ``compose`` on the
  cached graph), and the raw ceilings in the same process: fetching the snapshots' bytes, and
  one numpy pass over the loaded columns; from 10⁶ edges a term up, two cold composes at once
  against the same two one after the other, on a pool of two threads as the service runs them
  and in two processes of their own, warmed the same way (:func:`concurrency`). The process's
  allocator is tuned as the service's (:mod:`app.service.memory`).

Results go to ``OUT/scale.json``, a table, and ``OUT/scale.png`` (log-log, each step against
edges a term).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from app.core.graph import ModelEdges, build_graph
from app.core.graph import warm_up as warm_up_graph
from app.rl.recorder import EdgeBatch
from app.sdk.server_process import running_server
from app.service.compose import compose
from app.service.config import MiB, Settings
from app.service.memory import GiveBackWhenIdle, keep_freed_memory
from app.service.schemas import ComposeRequest
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store import snapshots
from app.service.store.db import make_engine, upgrade, write_session
from app.service.store.db import session_factory as sessions_of
from app.service.store.ingest import ingest
from app.service.store.subgraph import GraphCache, cache_key, load_graph, load_terms
from app.solvers import Objective, exact, warm_up

SIZES = (10_000, 100_000, 1_000_000, 10_000_000)
QUICK_SIZES = (1_000, 10_000)
SHAPES = ("dag", "cycles")
REQUEST_LINES = 50_000
INGEST_LINES = (20_000, 50_000)
"""Lines a request when ingest is measured: both sizes issue 10's target names."""
INGEST_UP_TO = 2_000_000
"""Edges a term up to which ingest is measured (its rate is per row: a larger term only takes
longer)."""
CONCURRENT_FROM = 1_000_000
"""From this size up, two cold composes also run at once (the quick run: at its largest)."""
CONCURRENT_ROUNDS = 5
"""Rounds of (two one after the other, two at once) whose ratios' median is reported: one
round's ratio swings with what else the machine runs meanwhile."""
CYCLE_HORIZON = 16
"""With cycles, backward induction costs horizon × edges: a short horizon, a goal it reaches."""


# -- the graphs ---------------------------------------------------------------------------------


def _width(shape: str, edges: int) -> int:
    """The grid side whose edge count is nearest ``edges``: 2W(W−1) or 4W(W−1)."""
    per = 2 if shape == "dag" else 4
    return max(2, round((1 + math.sqrt(1 + 4 * edges / per)) / 2))


def grid(shape: str, edges: int) -> dict[str, Any]:
    """The env and its edges sorted by ``(src, action)``: right/down moves (a DAG), or all four
    (cycles); off-grid moves do not exist."""
    w = _width(shape, edges)
    moves = [(0, 1), (1, 0)] if shape == "dag" else [(0, 1), (1, 0), (0, -1), (-1, 0)]
    cells = np.arange(w * w, dtype=np.int64)
    r, c = cells // w, cells % w
    parts = []
    for a, (dr, dc) in enumerate(moves):
        ok = (r + dr >= 0) & (r + dr < w) & (c + dc >= 0) & (c + dc < w)
        parts.append((cells[ok], np.full(int(ok.sum()), a, dtype=np.int64),
                      ((r + dr) * w + c + dc)[ok]))
    src, action, dst = (np.concatenate([p[i] for p in parts]) for i in range(3))
    order = np.lexsort((action, src))
    if shape == "dag":
        goal, horizon = w * w - 1, 4 * w
    else:
        k = min(CYCLE_HORIZON // 2, w - 1)
        goal, horizon = k * w + k, CYCLE_HORIZON
    return {"W": w, "n_states": w * w, "n_actions": len(moves), "goal": goal,
            "horizon": horizon, "src": src[order], "action": action[order], "dst": dst[order]}


def term(g: dict[str, Any], seed: int) -> EdgeBatch:
    """One term's values on the grid's edges: integer rewards in −5..5, a random q, visits."""
    rng = np.random.default_rng(seed)
    n = len(g["src"])
    return EdgeBatch(g["src"], g["action"], g["dst"], rng.random(n),
                     rng.integers(-5, 6, n).astype(np.float64), rng.integers(1, 100, n))


def _rows(model_id: int, batch: EdgeBatch) -> list[tuple[Any, ...]]:
    return list(zip([model_id] * len(batch), batch.src.tolist(), batch.action.tolist(),
                    batch.dst.tolist(), batch.q.tolist(), batch.reward.tolist(),
                    batch.visits.tolist(), strict=True))


# -- measuring ----------------------------------------------------------------------------------


def rss_mb() -> float:
    """This process's peak resident set so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _is_postgres(url: str) -> bool:
    return url.startswith("postgresql")


def shuffled(edges: EdgeBatch, seed: int) -> EdgeBatch:
    """The same edges in a random order: a worker's requests carry states as it meets them,
    not in key order."""
    order = np.random.default_rng(seed).permutation(len(edges))
    return EdgeBatch(edges.src[order], edges.action[order], edges.dst[order], edges.q[order],
                     edges.reward[order], edges.visits[order])


def ingest_path(engine: Engine, model_id: int, edges: EdgeBatch) -> float:
    """Seconds in the store's ingest (parse, stage, merge) without the HTTP transport, one
    request per 50 000 lines; encoding the NDJSON, the client's work, is not counted."""
    total = 0.0
    for part in edges.chunks(REQUEST_LINES):
        body = part.to_ndjson()
        t0 = time.perf_counter()
        ingest(engine, model_id, io.BytesIO(body), 20_000)
        total += time.perf_counter() - t0
    return total


def raw_load(url: str, model_id: int, edges: EdgeBatch, lines: int = REQUEST_LINES) -> float:
    """Seconds of a raw load of the same rows into ``edges`` (building the tuples is not
    counted): SQLite ``executemany`` of an INSERT, PostgreSQL binary ``COPY``, one transaction
    per ``lines`` rows."""
    from qstore_lab.bench_postgres import COPY_EDGES, EDGE_TYPES, libpq

    total = 0.0
    if _is_postgres(url):
        import psycopg

        with psycopg.connect(libpq(url)) as pg, pg.cursor() as cur:
            for part in edges.chunks(lines):
                rows = _rows(model_id, part)
                t0 = time.perf_counter()
                with cur.copy(COPY_EDGES) as copy:
                    copy.set_types(EDGE_TYPES)
                    for row in rows:
                        copy.write_row(row)
                pg.commit()
                total += time.perf_counter() - t0
        return total
    import sqlite3

    con = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None)
    con.execute("PRAGMA synchronous=NORMAL")
    sql = ("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
           " VALUES (?, ?, ?, ?, ?, ?, ?)")
    for part in edges.chunks(lines):
        rows = _rows(model_id, part)
        t0 = time.perf_counter()
        con.execute("BEGIN IMMEDIATE")
        con.executemany(sql, rows)
        con.execute("COMMIT")
        total += time.perf_counter() - t0
    con.close()
    return total


def _empty_edges(engine: Engine) -> None:
    """Empty the edge table (PostgreSQL: a new, empty file for it and its indexes), so that
    each load goes into the same empty indexed table."""
    with engine.begin() as conn:
        conn.exec_driver_sql("TRUNCATE edges" if conn.dialect.name == "postgresql"
                             else "DELETE FROM edges")


def _stored(engine: Engine, model_id: int) -> int:
    with Session(engine) as session:
        return edge_repo.count_edges(session, [model_id])[model_id]


def ingest_run(url: str, shape: str, edges: int) -> dict[str, Any]:
    """One worker over HTTP (a server on loopback, NDJSON bodies encoded beforehand) against
    a raw load of the same rows in the same transactions, for each request size of
    :data:`INGEST_LINES`: one term's edges in a random order, each load into the emptied
    edge table, the two alternating (raw, HTTP, HTTP, raw, …) so that a drift in the machine's
    load falls on both."""
    from qstore_lab.bench_postgres import post_stream

    engine = make_engine(url)
    g = grid(shape, edges)
    with write_session(sessions_of(engine)) as session:
        env = env_repo.create_env(session, name=f"{shape}-{g['W']}", n_states=g["n_states"],
                                  n_actions=g["n_actions"], start=0, goals=[g["goal"]],
                                  horizon=g["horizon"])
        model_id = model_repo.create_model(session, env, task="ingest", algorithm="external",
                                           gamma=1.0).id
    rows = shuffled(term(g, 1), seed=3)
    n = len(rows)
    out: dict[str, Any] = {}
    with running_server(url) as base:
        for k, lines in enumerate(INGEST_LINES):
            bodies = [part.to_ndjson() for part in rows.chunks(lines)]
            seconds = {}
            for how in ("raw", "http") if k % 2 == 0 else ("http", "raw"):
                _empty_edges(engine)
                seconds[how] = (timed(lambda: post_stream(base, model_id, bodies))  # noqa: B023
                                if how == "http" else raw_load(url, model_id, rows, lines))
                assert _stored(engine, model_id) == n, f"{how}: not every edge stored"
            out[f"http_{lines}_rows_per_s"] = n / seconds["http"]
            out[f"raw_{lines}_rows_per_s"] = n / seconds["raw"]
            out[f"http_vs_raw_{lines}"] = seconds["raw"] / seconds["http"]
    engine.dispose()
    return out


def fetch_rows(engine: Engine, model_id: int) -> float:
    """Seconds of one plain fetch of a model's rows in key order on the driver's cursor."""
    with engine.connect() as conn:
        cursor = conn.connection.cursor()
        p = "?" if conn.dialect.name == "sqlite" else "%s"
        t0 = time.perf_counter()
        cursor.execute("SELECT src, action, dst, q, reward, visits FROM edges"
                       f" WHERE model_id = {p} ORDER BY src, action", (model_id,))
        while cursor.fetchmany(65_536):
            pass
        elapsed = time.perf_counter() - t0
        cursor.close()
    return elapsed


def prepare(url: str, shape: str, edges: int) -> dict[str, Any]:
    """Register the env and two models, store their edges (raw), seal them and write their
    snapshots."""
    engine = make_engine(url)
    g = grid(shape, edges)
    name = f"{shape}-{g['W']}"
    with write_session(sessions_of(engine)) as session:
        env = env_repo.create_env(session, name=name, n_states=g["n_states"],
                                  n_actions=g["n_actions"], start=0, goals=[g["goal"]],
                                  horizon=g["horizon"])
        ids = [model_repo.create_model(session, env, task=t, algorithm="external", gamma=1.0).id
               for t in ("a", "b")]
    # both raw: ingest is measured in a database of its own (``ingest_run``)
    raw_s = raw_load(url, ids[0], term(g, 1)) + raw_load(url, ids[1], term(g, 2))
    seal_s, read_s = [], []
    for model_id in ids:
        with write_session(sessions_of(engine)) as session:
            found = model_repo.get_model(session, model_id)
            assert found is not None
            model_repo.seal_model(session, found[0])
        read_s.append(fetch_rows(engine, model_id))
        t0 = time.perf_counter()
        assert snapshots.store(engine, model_id)
        seal_s.append(time.perf_counter() - t0)
    engine.dispose()
    n = len(g["src"])
    return {"env": name, "ids": ids, "edges_per_term": n, "W": g["W"],
            "raw_rows_per_s": 2 * n / raw_s,
            "seal_s": statistics.fmean(seal_s), "read_rows_s": statistics.fmean(read_s),
            "prepare_rss_mb": rss_mb()}


def _snapshot_bytes(engine: Engine, ids: list[int]) -> float:
    """Seconds to fetch the snapshots' chunks and nothing else: the floor under a load."""
    with engine.connect() as conn:
        t0 = time.perf_counter()
        for model_id in ids:
            with snapshots.chunk_rows(conn, model_id, "data") as rows:
                for _ in rows:
                    pass
        return time.perf_counter() - t0


def _numpy_pass(terms: list[ModelEdges]) -> float:
    """Seconds of one numpy reduction over every loaded column: the floor of any pass."""
    t0 = time.perf_counter()
    for t in terms:
        for name in snapshots.COLUMNS:
            np.add.reduce(getattr(t, name))
    return time.perf_counter() - t0


def _cold(engine: Engine, env: Any, refs: list[model_repo.ModelRef]) -> dict[str, float]:
    """One cold compose, step by step: load the terms, build the graph, solve it."""
    goals = np.asarray(env.goals, dtype=np.int64)
    with Session(engine) as session:
        t0 = time.perf_counter()
        terms = load_terms(session, env, refs, env.start)
        t1 = time.perf_counter()
    numpy_pass_s = _numpy_pass(terms)
    t_build = time.perf_counter()
    graph = build_graph(terms, env.n_actions, env.start, goals)
    del terms  # as a compose drops them (``load_graph``): the solve runs on the graph alone
    t2 = time.perf_counter()
    solution = exact(graph, Objective((1.0, 1.0), goals, env.horizon))
    t3 = time.perf_counter()
    return {"load_s": t1 - t0, "build_s": t2 - t_build, "solve_s": t3 - t2, "return": solution.ret,
            "graph_edges": graph.n_edges, "numpy_pass_s": numpy_pass_s}


def _thread_faults() -> int:
    """This thread's page faults so far that took no I/O: a compose that reuses the freed
    memory (:mod:`app.service.memory`) takes none."""
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt


def _thread_clock() -> tuple[float, float] | None:
    """This thread's seconds on a core and waiting for one so far (the kernel's schedstat),
    ``None`` where it keeps none."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            on_cpu, waiting = f.read().split()[:2]
    except (OSError, ValueError):
        return None
    return int(on_cpu) / 1e9, int(waiting) / 1e9


def _timed_cold(engine: Engine, env: Any, refs: list[model_repo.ModelRef]) -> dict[str, Any]:
    """One cold compose on this thread: when it started and ended, and how its wall time
    splits into on a core, waiting for a core (the machine's other work), and the rest:
    waiting on a lock (the GIL, the memory map's), or on I/O — what two composes in one
    process can serialise on."""
    f0, c0, t0 = _thread_faults(), _thread_clock(), time.perf_counter()
    steps = _cold(engine, env, refs)
    t1, c1 = time.perf_counter(), _thread_clock()
    out: dict[str, Any] = {"start": t0, "end": t1, "page_faults": _thread_faults() - f0,
                           **{k: steps[k] for k in ("load_s", "build_s", "solve_s")}}
    if c0 is not None and c1 is not None:
        on_cpu, waiting = c1[0] - c0[0], c1[1] - c0[1]
        out.update(on_cpu_s=on_cpu, cpu_wait_s=waiting, other_wait_s=t1 - t0 - on_cpu - waiting)
    return out


_worker: dict[str, Any] = {}
"""A control process's engine, env, model refs and barrier (:func:`_control_process`)."""


def _composer(url: str, env_name: str, ids: list[int]
              ) -> tuple[Engine, Any, list[model_repo.ModelRef]]:
    """Set this process up to compose as the service's does — its allocator tuned
    (``QSTORE_MALLOC_KEEP_MB``), its kernels warm, an engine of its own — and look up the env
    and the models' refs."""
    keep_freed_memory(Settings().malloc_keep_mb * MiB)
    warm_up_graph()
    warm_up()
    engine = make_engine(url)
    with Session(engine) as session:
        env = env_repo.get_env(session, env_name)
        assert env is not None
        refs_by_id = model_repo.get_model_refs(session, ids)
    return engine, env, [refs_by_id[m] for m in ids]


def _control_process(url: str, env_name: str, ids: list[int], ready: Any) -> None:
    """Start one control process as the service starts its compose threads."""
    engine, env, refs = _composer(url, env_name, ids)
    _worker.update(engine=engine, env=env, refs=refs, ready=ready)


def _control_cold() -> dict[str, Any]:
    """One cold compose in a control process, once both are ready to start theirs."""
    _worker["ready"].wait()
    return _timed_cold(_worker["engine"], _worker["env"], _worker["refs"])


def _span(composes: list[dict[str, Any]]) -> float:
    return float(max(c["end"] for c in composes) - min(c["start"] for c in composes))


def concurrency(url: str, engine: Engine, env: Any, refs: list[model_repo.ModelRef],
                rounds: int = CONCURRENT_ROUNDS) -> dict[str, Any]:
    """Two cold composes at once against the same two one after the other, as the service
    runs them: on a pool of two threads (its compose pool), each thread warmed by a compose
    first; and, the control, in two processes of their own, started and warmed the same way:
    the same two composes without a GIL or an address space to share (if threads take
    longer, something the process shares is what they wait for). ``rounds`` rounds of the
    three, each ratio of one round's own sequential pair; medians. Per compose (medians): its
    load, build and solve, and its seconds on a core, waiting for a core, and waiting on
    anything else (see :func:`_timed_cold`)."""
    import multiprocessing

    def one() -> dict[str, Any]:
        return _timed_cold(engine, env, refs)

    ctx = multiprocessing.get_context("forkserver")  # fresh processes: no parent's pages
    control = ProcessPoolExecutor(2, mp_context=ctx, initializer=_control_process,
                                  initargs=(url, env.name, [r.id for r in refs], ctx.Barrier(2)))

    def two_processes() -> list[dict[str, Any]]:
        # each waits for the other at the barrier, so each of the two runs on its own process
        return [f.result() for f in [control.submit(_control_cold) for _ in range(2)]]

    seen: dict[str, list[dict[str, Any]]] = {"sequential": [], "threads": [], "processes": []}
    ratios: dict[str, list[float]] = {"threads": [], "processes": []}
    with control, GiveBackWhenIdle(2, Settings().malloc_idle_s,
                                   thread_name_prefix="bench-compose") as pool:
        ready = threading.Barrier(2)
        for f in [pool.submit(lambda: (ready.wait(), one())) for _ in range(2)]:
            f.result()
        two_processes()  # the control's warm-up compose
        for _ in range(rounds):
            for way in ("threads", "processes"):
                pair = [pool.submit(one).result() for _ in range(2)]
                seen["sequential"] += pair
                both = ([f.result() for f in [pool.submit(one) for _ in range(2)]]
                        if way == "threads" else two_processes())
                seen[way] += both
                ratios[way].append(_span(both) / _span(pair))
    out: dict[str, Any] = {"concurrent_vs_sequential": statistics.median(ratios["threads"]),
                           "processes_vs_sequential": statistics.median(ratios["processes"]),
                           "concurrent_rounds": ratios["threads"],
                           "processes_rounds": ratios["processes"]}
    for way, composes in seen.items():
        out[f"{way}_compose_s"] = statistics.median(c["end"] - c["start"] for c in composes)
        for part in ("load_s", "build_s", "solve_s", "on_cpu_s", "cpu_wait_s", "other_wait_s",
                     "page_faults"):
            if all(part in c for c in composes):
                out[f"{way}_{part}"] = statistics.median(c[part] for c in composes)
    return out


def compose_run(url: str, env_name: str, ids: list[int], concurrent: bool) -> dict[str, Any]:
    """A cold compose in a fresh process, its peak RSS, a warm one, the raw ceilings; the
    process set up as the service's (:func:`_composer`)."""
    engine, env, refs = _composer(url, env_name, ids)
    with Session(engine) as session:
        for ref in refs:  # the snapshots must serve the load, not the edge table
            assert snapshots.read(session, ref) is not None
    baseline = rss_mb()
    cold = _cold(engine, env, refs)
    peak = rss_mb()
    out: dict[str, Any] = {**cold, "cold_s": cold["load_s"] + cold["build_s"] + cold["solve_s"],
                           "baseline_rss_mb": baseline, "peak_rss_mb": peak}
    cache = GraphCache(10**9)
    settings = Settings(database_url=url)
    with Session(engine) as session:
        cache.put(cache_key(refs, env.start), load_graph(session, env, refs, env.start))
        cache.envs[env.name] = env
        request = ComposeRequest.model_validate(
            {"env": env.name, "terms": [{"model": m} for m in ids]})
        warm = [timed(lambda: compose(session, cache, request, settings)) for _ in range(3)]
    out["warm_s"] = statistics.median(warm)
    out["snapshot_bytes_s"] = _snapshot_bytes(engine, ids)
    if concurrent:
        out.update(concurrency(url, engine, env, refs))
    engine.dispose()
    return out


# -- the run ------------------------------------------------------------------------------------


def _child(*args: str) -> dict[str, Any]:
    """Run one step in a fresh interpreter; its result is the last line it prints."""
    done = subprocess.run([sys.executable, "-m", "qstore_lab.bench_scale", *args],
                          check=True, capture_output=True, text=True)
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


@contextmanager
def _database(kind: str, tmp: Path, label: str) -> Iterator[str]:
    if kind == "postgresql":
        from qstore_lab.bench_postgres import scratch_database

        with scratch_database() as url:
            yield url
        return
    path = tmp / f"{label}.db"
    url = f"sqlite:///{path}"
    upgrade(url)
    try:
        yield url
    finally:
        for suffix in ("", "-wal", "-shm"):
            Path(f"{path}{suffix}").unlink(missing_ok=True)


def slope(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope of log y against log x."""
    if len(xs) < 2:
        return None
    return float(np.polyfit(np.log10(xs), np.log10(ys), 1)[0])


def run_scale(quick: bool, kinds: list[str], sizes: tuple[int, ...] | None = None,
              shapes: tuple[str, ...] = SHAPES, log: Path | None = None
              ) -> list[dict[str, Any]]:
    """Every database × shape × size; each row is also appended to ``log`` (JSON lines) as it
    is measured, so that a long run's finished rows survive it."""
    sizes = sizes or (QUICK_SIZES if quick else SIZES)
    concurrent_from = sizes[-1] if quick else CONCURRENT_FROM
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            for shape in shapes:
                for size in sizes:
                    print(f"scale: {kind} {shape} {size} edges a term ...", flush=True)
                    ingested: dict[str, Any] = {}
                    if size <= INGEST_UP_TO:
                        with _database(kind, Path(tmp), f"{shape}-{size}-ingest") as url:
                            ingested = _child("ingest", url, shape, str(size))
                    with _database(kind, Path(tmp), f"{shape}-{size}") as url:
                        prepared = _child("prepare", url, shape, str(size))
                        composed = _child("compose", url, prepared["env"],
                                          ",".join(map(str, prepared["ids"])),
                                          "1" if size >= concurrent_from else "0")
                    n = prepared["edges_per_term"]
                    rows.append({
                        "database": kind, "shape": shape, **ingested, **prepared, **composed,
                        "seal_vs_read": prepared["seal_s"] / prepared["read_rows_s"],
                        "bytes_per_edge_term": (composed["peak_rss_mb"]
                                                - composed["baseline_rss_mb"]) * 2**20 / (2 * n),
                    })
                    if log is not None:
                        with log.open("a") as f:
                            f.write(json.dumps(rows[-1]) + "\n")
    return rows


SUMMARY = (("database", "db"), ("shape", "shape"), ("edges_per_term", "edges a term"),
           *((f"{what}_{lines}_rows_per_s", f"{label} rows/s ({lines} a request)")
             for lines in INGEST_LINES for what, label in (("http", "HTTP"), ("raw", "raw"))),
           *((f"http_vs_raw_{lines}", f"HTTP / raw ({lines})") for lines in INGEST_LINES),
           ("raw_rows_per_s", "prepare: raw load rows/s"), ("seal_s", "seal s"),
           ("read_rows_s", "read rows s"), ("seal_vs_read", "seal / read"),
           ("load_s", "load s"), ("build_s", "build s"), ("solve_s", "solve s"),
           ("cold_s", "cold s"), ("warm_s", "warm s"), ("snapshot_bytes_s", "snapshot bytes s"),
           ("numpy_pass_s", "numpy pass s"), ("peak_rss_mb", "peak RSS MB"),
           ("bytes_per_edge_term", "B / edge-term"),
           ("concurrent_vs_sequential", "2 at once / 1 after the other"),
           ("processes_vs_sequential", "2 processes at once / 1 after the other"),
           ("sequential_compose_s", "cold again s"),
           ("threads_cpu_wait_s", "2 at once: waiting for a core s"),
           ("threads_other_wait_s", "2 at once: waiting on a lock or I/O s"),
           ("threads_page_faults", "2 at once: page faults a compose"))


def table(rows: list[dict[str, Any]]) -> str:
    def fmt(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
        return f"{v:,}" if isinstance(v, int) else str(v)

    lines = ["| " + " | ".join(h for _, h in SUMMARY) + " |", "|" + "---|" * len(SUMMARY)]
    lines += ["| " + " | ".join(fmt(r.get(k)) for k, _ in SUMMARY) + " |" for r in rows]
    return "\n".join(lines)


def slopes(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The log-log slope of the cold compose and its steps against edges, from 10⁵ edges up
    (the whole run's sizes in a quick run)."""
    out = []
    groups = sorted({(r["database"], r["shape"]) for r in rows})
    for db, shape in groups:
        rs = [r for r in rows if (r["database"], r["shape"]) == (db, shape)]
        big = [r for r in rs if r["edges_per_term"] >= 90_000] or rs
        xs = [float(r["edges_per_term"]) for r in big]
        out.append({"database": db, "shape": shape, **{
            f"slope_{k}": slope(xs, [max(float(r[k]), 1e-6) for r in big])
            for k in ("cold_s", "load_s", "build_s", "solve_s", "seal_s", "peak_rss_mb")}})
    return out


_HTTP_RATE = f"http_{INGEST_LINES[-1]}_rows_per_s"


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(r["database"], r["shape"]) for r in rows})
    cols = min(2, len(groups))
    lines = -(-len(groups) // cols)
    fig, axes = plt.subplots(lines, cols, figsize=(6.5 * cols, 4.8 * lines), squeeze=False)
    series = (("cold_s", "cold compose"), ("load_s", "load (snapshots)"), ("build_s", "build"),
              ("solve_s", "solve"), ("warm_s", "warm compose"), ("seal_s", "seal"),
              ("read_rows_s", "read rows once"), ("snapshot_bytes_s", "snapshot bytes (raw)"),
              ("numpy_pass_s", "numpy pass (raw)"),
              ("ingest_s", f"ingest a term over HTTP ({INGEST_LINES[-1]} a request)"))
    for ax, (db, shape) in zip(axes.flat, groups, strict=False):
        rs = sorted((r for r in rows if (r["database"], r["shape"]) == (db, shape)),
                    key=lambda r: r["edges_per_term"])
        for key, label in series:
            pts = [(r["edges_per_term"], r["edges_per_term"] / r[_HTTP_RATE]
                    if key == "ingest_s" else r[key]) for r in rs
                   if key != "ingest_s" or _HTTP_RATE in r]
            style = ":" if "raw" in label else "-"
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, marker="o",
                      markersize=3, label=label)
        ax.set_title(f"{db}, {shape}")
        ax.set_xlabel("edges a term (two terms)")
        ax.set_ylabel("seconds")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(groups):]:
        ax.set_visible(False)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(rows: list[dict[str, Any]], out: Path) -> None:
    """``scale.json``, ``scale.png`` and the table, from the measured rows."""
    fitted = slopes(rows)
    (out / "scale.json").write_text(json.dumps({"rows": rows, "slopes": fitted}, indent=2)
                                    + "\n")
    plot(rows, out / "scale.png")
    print(f"\n## scale\n\n{table(rows)}\n")
    for s in fitted:
        print(s)
    print(f"\nresults in {out}/ (scale.json, scale.png)")


def _choices(given: str | None, allowed: tuple[str, ...], what: str) -> tuple[str, ...] | None:
    if given is None:
        return None
    picked = tuple(x.strip() for x in given.split(",") if x.strip())
    bad = [x for x in picked if x not in allowed]
    if bad or not picked:
        raise SystemExit(f"--{what}: expected some of {', '.join(allowed)}, got {given!r}")
    return picked


def _sizes(given: str | None) -> tuple[int, ...] | None:
    if given is None:
        return None
    try:
        sizes = tuple(int(x) for x in given.split(",") if x.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 4:
        raise SystemExit(f"--sizes: expected edge counts of at least 4, got {given!r}")
    return sizes


def run_bench_scale(quick: bool, out_dir: str, sizes: str | None = None,
                    shapes: str | None = None, databases: str | None = None
                    ) -> list[dict[str, Any]]:
    """``sizes``, ``shapes``, ``databases``: comma-separated choices (``None``: every one;
    PostgreSQL only if reachable)."""
    from qstore_lab.bench_postgres import unreachable

    picked_sizes = _sizes(sizes)
    picked_shapes = _choices(shapes, SHAPES, "shapes") or SHAPES
    kinds = list(_choices(databases, ("sqlite", "postgresql"), "databases")
                 or ("sqlite", "postgresql"))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    problem = unreachable() if "postgresql" in kinds else None
    if problem is not None:
        if databases is not None:
            raise SystemExit(f"{problem}: --databases names postgresql")
        print(f"{problem}: the PostgreSQL half is skipped", flush=True)
        kinds.remove("postgresql")
    rows = run_scale(quick, kinds, sizes=picked_sizes, shapes=picked_shapes,
                     log=out / "scale.jsonl")
    report(rows, out)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(prog="bench_scale")
    parser.add_argument("step", choices=("ingest", "prepare", "compose"))
    parser.add_argument("args", nargs="+")
    args = parser.parse_args()
    if args.step in ("ingest", "prepare"):
        url, shape, size = args.args
        result = (ingest_run if args.step == "ingest" else prepare)(url, shape, int(size))
    else:
        url, env, ids, concurrent = args.args
        result = compose_run(url, env, [int(i) for i in ids.split(",")], concurrent == "1")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
