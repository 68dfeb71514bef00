"""PostgreSQL benchmarks: ingest over HTTP against raw psycopg ``COPY`` of the same rows into
the same table, staging by ``COPY`` against ``executemany``, eight concurrent workers, and
loading a 10^6-edge model against a raw psycopg fetch of the same rows — each ratio measured
in one run.

They run on a scratch database (``qstore_bench_<random>``) made on the server that
``QSTORE_BENCH_POSTGRES_URL`` names (a role that may create databases; default
``postgresql+psycopg://qstore:qstore@127.0.0.1:5432/postgres``) and dropped afterwards.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from sqlalchemy import make_url

from app.rl.recorder import EdgeBatch
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.service.store import edges as edge_repo
from app.service.store import models as model_repo
from app.service.store import staging
from app.service.store.db import make_engine, session_factory, upgrade, write_session
from app.service.store.tables import Model
from qstore_lab.bench import edge_rows

DEFAULT_URL = "postgresql+psycopg://qstore:qstore@127.0.0.1:5432/postgres"
EDGE_TYPES = ("int4", "int8", "int4", "int8", "float8", "float8", "int8")
"""``edges (model_id, src, action, dst, q, reward, visits)`` for a binary COPY."""
COPY_EDGES = ("COPY edges (model_id, src, action, dst, q, reward, visits)"
              " FROM STDIN (FORMAT BINARY)")
UPSERT = edge_repo.upsert_statement("%s")
"""The service's own upsert, on psycopg's cursor."""


def admin_url() -> str:
    return os.environ.get("QSTORE_BENCH_POSTGRES_URL", DEFAULT_URL)


def libpq(url: str) -> str:
    """The conninfo psycopg takes, of a SQLAlchemy URL."""
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


def unreachable() -> str | None:
    """Why the PostgreSQL benchmarks cannot run, or ``None``."""
    try:
        import psycopg
    except ImportError:
        return "psycopg is not installed (pip install -e '.[postgres]')"
    try:
        with psycopg.connect(libpq(admin_url()), connect_timeout=5):
            return None
    except psycopg.Error as exc:
        shown = make_url(admin_url()).render_as_string(hide_password=True)
        return f"PostgreSQL not reachable at {shown}: {str(exc).strip().splitlines()[0]}"


@contextmanager
def scratch_database() -> Iterator[str]:
    """A fresh database at the newest schema; its SQLAlchemy URL. Dropped on exit."""
    import psycopg
    from psycopg import sql

    admin = make_url(admin_url())
    name = f"qstore_bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(libpq(admin_url()), autocommit=True) as pg:
        pg.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
    url = admin.set(database=name).render_as_string(hide_password=False)
    try:
        upgrade(url)
        yield url
    finally:
        with psycopg.connect(libpq(admin_url()), autocommit=True) as pg:
            drop_database(pg, name)


def drop_database(pg: Any, name: str) -> None:
    """Drop database ``name`` over the autocommit connection ``pg``. A plain DROP ends an
    autovacuum worker busy in it (one often is, after a large load), which ``WITH (FORCE)``
    may not: the worker is no role's session, so only a role with ``pg_signal_backend`` may
    terminate it. FORCE is for a session still open in it."""
    import psycopg
    from psycopg import sql

    try:
        pg.execute(sql.SQL("DROP DATABASE IF EXISTS {}").format(sql.Identifier(name)))
    except psycopg.errors.ObjectInUse:
        pg.execute(sql.SQL("DROP DATABASE IF EXISTS {} WITH (FORCE)").format(
            sql.Identifier(name)))


def grid_edges(size: int, task: str, seed: int) -> EdgeBatch:
    from qstore_lab.bench import _grid_edges

    return _grid_edges(size, task, seed)


def bodies_of(edges: EdgeBatch, batch: int) -> list[bytes]:
    """The NDJSON requests a worker sends, ``batch`` edges each."""
    return [part.to_ndjson() for part in edges.chunks(batch)]


def new_models(url: str, size: int, tasks: Sequence[str]) -> tuple[Any, list[int]]:
    from qstore_lab.bench import _store_env_models

    return _store_env_models(url, size, list(tasks))


def raw_copy(url: str, rows: list[tuple[Any, ...]], batch: int) -> float:
    """Seconds for psycopg's binary ``COPY`` of ``rows`` straight into ``edges``, one
    transaction per ``batch`` rows (as the HTTP path commits one per request)."""
    import psycopg

    with psycopg.connect(libpq(url)) as pg, pg.cursor() as cur:
        t0 = time.perf_counter()
        for k in range(0, len(rows), batch):
            with cur.copy(COPY_EDGES) as copy:
                copy.set_types(EDGE_TYPES)
                for row in rows[k:k + batch]:
                    copy.write_row(row)
            pg.commit()
        return time.perf_counter() - t0


def raw_executemany(url: str, rows: list[tuple[Any, ...]], batch: int) -> float:
    """Seconds for psycopg's ``executemany`` of the upsert, one transaction per batch."""
    import psycopg

    with psycopg.connect(libpq(url)) as pg, pg.cursor() as cur:
        t0 = time.perf_counter()
        for k in range(0, len(rows), batch):
            cur.executemany(UPSERT, rows[k:k + batch])
            pg.commit()
        return time.perf_counter() - t0


def staging_rates(url: str, edges: EdgeBatch, batch: int) -> dict[str, float]:
    """Rows per second into the staging table: ``COPY`` (what ingest does) against
    ``executemany`` of an INSERT, the same rows in the same batches."""
    engine = make_engine(url)
    rows = [(i + 1, *r[1:]) for i, r in enumerate(edge_rows(0, edges))]
    out = {}
    try:
        with engine.connect() as conn:
            for name, stage in (("copy", staging.stage_edges),
                                ("executemany", _stage_by_executemany)):
                t0 = time.perf_counter()
                for k in range(0, len(rows), batch):
                    with conn.begin():
                        staging.open_staging(conn)
                        stage(conn, rows[k:k + batch])
                out[name] = len(rows) / (time.perf_counter() - t0)
            with conn.begin():
                staging.open_staging(conn)
    finally:
        engine.dispose()
    return out


def _stage_by_executemany(conn: Any, rows: Sequence[tuple[Any, ...]]) -> None:
    cursor = conn.connection.cursor()
    try:
        # the columns named: the table also has a vector model's rewards, which these rows lack
        cursor.executemany("INSERT INTO qstore_staging (line, src, action, dst, q, reward, visits)"
                           " VALUES (%s, %s, %s, %s, %s, %s, %s)", rows)
    finally:
        cursor.close()


def post_stream(base_url: str, model_id: int, bodies: Sequence[bytes]) -> None:
    with Client(base_url) as client:
        for body in bodies:
            client.post_edges(model_id, body)


def concurrent_posts(base_url: str, jobs: Sequence[tuple[int, Sequence[bytes]]]) -> float:
    """Seconds for one thread per ``(model, bodies)`` to post all its bodies at once."""
    errors: list[BaseException] = []

    def run(model_id: int, bodies: Sequence[bytes]) -> None:
        try:
            post_stream(base_url, model_id, bodies)
        except BaseException as exc:  # re-raised below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=job) for job in jobs]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return time.perf_counter() - t0


def bench_ingest_postgres(size: int, repeats: int = 3, batch: int = 20_000,
                          workers: int = 8) -> dict[str, Any]:
    """One worker over HTTP into PostgreSQL against raw psycopg COPY (and executemany) of
    the same rows into the same table; staging by COPY against executemany; eight workers
    at once into one server process and into ``--workers 2``."""
    edges = grid_edges(size, "path", seed=0)
    bodies = bodies_of(edges, batch)
    n = len(edges)
    with scratch_database() as url:
        _, ids = new_models(url, size, ["path"] * (3 * repeats + 3 * workers))
        http_s, copy_s, many_s, piped_s = [], [], [], []
        with running_server(url) as base:
            for r in range(repeats):
                http_id, copy_id, many_id = ids[3 * r:3 * r + 3]
                t0 = time.perf_counter()
                post_stream(base, http_id, bodies)
                http_s.append(time.perf_counter() - t0)
                copy_s.append(raw_copy(url, edge_rows(copy_id, edges), batch))
                if r == 0:
                    many_s.append(raw_executemany(url, edge_rows(many_id, edges), batch))
            # the same worker with two requests in flight (its next batch is sent while the
            # last one merges): halves of the stream, two models
            pair = ids[3 * repeats:3 * repeats + 2]
            piped_s.append(concurrent_posts(base, [(pair[0], bodies[0::2]),
                                                   (pair[1], bodies[1::2])]))
            group = ids[3 * repeats + 2:3 * repeats + 2 + workers]
            eight_s = concurrent_posts(base, [(m, bodies) for m in group])
        group2 = ids[3 * repeats + 2 + workers:3 * repeats + 2 + 2 * workers]
        with running_server(url, workers=2) as base:
            eight2_s = concurrent_posts(base, [(m, bodies) for m in group2])
        staging = staging_rates(url, edges, batch)
    http, copy = statistics.median(http_s), statistics.median(copy_s)
    return {
        "W": size,
        "edges": n,
        "batch_lines": batch,
        "http_rows_per_s": n / http,
        "raw_copy_rows_per_s": n / copy,
        "http_vs_raw_copy": copy / http,
        "raw_executemany_rows_per_s": n / many_s[0],
        "http_2_in_flight_rows_per_s": n / piped_s[0],
        "staging_copy_rows_per_s": staging["copy"],
        "staging_executemany_rows_per_s": staging["executemany"],
        f"{workers}_workers_rows_per_s": workers * n / eight_s,
        f"{workers}_workers_2_procs_rows_per_s": workers * n / eight2_s,
    }


def bench_ingest_sqlite_concurrent(size: int, batch: int = 20_000,
                                   workers: int = 8) -> dict[str, Any]:
    """Eight workers at once into one server on SQLite: the aggregate, for comparison."""
    import tempfile
    from pathlib import Path

    edges = grid_edges(size, "path", seed=0)
    bodies = bodies_of(edges, batch)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'eight.db'}"
        upgrade(url)
        _, ids = new_models(url, size, ["path"] * workers)
        with running_server(url) as base:
            seconds = concurrent_posts(base, [(m, bodies) for m in ids])
    return {"W": size, "edges": len(edges), f"{workers}_workers_rows_per_s":
            workers * len(edges) / seconds}


def bench_graph_postgres(size: int, repeats: int = 3) -> dict[str, Any]:
    """Two 10^6-edge models loaded from PostgreSQL against a raw psycopg fetch of the same
    rows; the recursive query from another start; build and solve."""
    import psycopg

    from qstore_lab.bench import (
        WEIGHTS,
        build_and_solve,
        graph_row,
        load_models,
        median_time,
    )

    with scratch_database() as url:
        env, ids = new_models(url, size, list(WEIGHTS))
        for model_id, (i, task) in zip(ids, enumerate(WEIGHTS), strict=True):
            raw_copy(url, edge_rows(model_id, grid_edges(size, task, seed=i)), 200_000)
        engine = make_engine(url)
        sessions = session_factory(engine)
        with write_session(sessions) as session:
            for model_id in ids:
                model_repo.seal_model(session, session.get_one(Model, model_id))
        with psycopg.connect(libpq(url), autocommit=True) as pg:
            pg.execute("VACUUM ANALYZE edges")
            n_rows = int(pg.execute("SELECT count(*) FROM edges").fetchone()[0])  # type: ignore[index]

        sql = ("SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = %s"
               " ORDER BY src, action")
        pg = psycopg.connect(libpq(url))

        def raw_fetch() -> None:
            for m in ids:
                pg.execute(sql, (m,)).fetchall()
            pg.rollback()

        reach_rows = 0

        def our_reach() -> None:
            nonlocal reach_rows
            reach_rows = load_models(sessions, ids, start=1)

        raw_fetch()  # warm the buffer cache for both sides alike
        raw_s = median_time(raw_fetch, repeats)
        ours_s = median_time(lambda: load_models(sessions, ids), repeats)
        reach_s = median_time(our_reach, 1)
        pg.close()
        solved = build_and_solve(sessions, env, ids, repeats)
        engine.dispose()
    return graph_row(size, n_rows, raw_s, ours_s, solved,
                     recursive_rows_per_s=reach_rows / reach_s)
