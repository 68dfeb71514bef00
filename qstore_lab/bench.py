"""``qstore bench``: compose against training from scratch, graph loading and the solver at
10^6 edges per model, and ingest over HTTP — each against its own baseline in the same run —;
and the helpers the other benchmarks share (:mod:`qstore_lab.run` runs them all).

Every figure is a median of repeats, and every target is a ratio measured in one run, so
that a shared, noisy machine moves both sides alike. Results go to ``OUT/<bench>.json`` and
are printed as a table.
"""

from __future__ import annotations

import sqlite3
import statistics
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from app.core.graph import Graph, build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.rl.evaluate import train_from_scratch, true_optimum
from app.rl.recorder import EdgeBatch
from app.sdk.client import Client
from app.sdk.server_process import running_server
from app.sdk.worker import StreamConfig, env_create, train_and_stream
from app.service.store import edges as edge_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store.db import make_engine, session_factory, upgrade, write_session
from app.service.store.subgraph import load_graph
from app.service.store.tables import Model
from app.solvers import Objective, exact

WEIGHTS = {"path": 1.0, "gold": 1.0}


def median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _sqlite_file(tmp: Path, name: str) -> tuple[str, Path]:
    path = tmp / name
    return f"sqlite:///{path}", path


def bench_compose(sizes: list[int], repeats: int = 3) -> list[dict[str, Any]]:
    """Compose ``path + gold`` with ``exact`` against training from scratch on the sum.

    ``http_floor_ms`` is a ``GET /health`` round trip on the same connection: what any
    request to the service costs before it does anything."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        url, _ = _sqlite_file(Path(tmp), "compose.db")
        with running_server(url) as base, Client(base) as client:
            engine = make_engine(url)
            sessions = session_factory(engine)
            for size in sizes:
                mdp = make_grid(size)
                config = TabularConfig()
                models = [
                    train_and_stream(client, mdp, task, TabularConfig(seed=i), StreamConfig(),
                                     progress=False)
                    for i, task in enumerate(WEIGHTS)
                ]
                body = {"env": mdp.name,
                        "terms": [{"model": m["id"], "weight": 1.0} for m in models]}
                t0 = time.perf_counter()
                result = client.compose(body)  # cold: loads the graph from the store
                cold_s = time.perf_counter() - t0
                http_s = median_time(partial(client.compose, body), 200)
                floor_s = median_time(client.health, 200)
                with sessions() as session:
                    env = env_repo.get_env(session, mdp.name)
                    assert env is not None
                    refs = model_repo.get_model_refs(session, [m["id"] for m in models])
                    graph = load_graph(session, env, [refs[m["id"]] for m in models], env.start)
                assert isinstance(graph, Graph)  # a built-in grid is deterministic
                objective = Objective((1.0, 1.0), mdp.goals, mdp.horizon)
                inproc_s = median_time(partial(exact, graph, objective), 200)
                scratch = [train_from_scratch(mdp, WEIGHTS, TabularConfig(seed=s))
                           for s in range(repeats)]
                scratch_s = statistics.median(s.train_seconds + s.inference_seconds
                                              for s in scratch)
                optimum = true_optimum(mdp, WEIGHTS).ret
                rows.append({
                    "W": size,
                    "edges": result["stats"]["edges"],
                    "scratch_ms": scratch_s * 1000,
                    "scratch_return": statistics.median(s.ret for s in scratch),
                    "compose_return": result["return"],
                    "optimum": optimum,
                    "compose_inproc_ms": inproc_s * 1000,
                    "compose_http_ms": http_s * 1000,
                    "compose_http_cold_ms": cold_s * 1000,
                    "http_floor_ms": floor_s * 1000,
                    "speedup_inproc": scratch_s / inproc_s,
                    "speedup_http": scratch_s / http_s,
                    "episodes": config.episodes,
                })
            engine.dispose()
    return rows


def _grid_edges(size: int, task: str, seed: int) -> EdgeBatch:
    """Every edge of a right/down grid, with its true reward and a random q."""
    mdp = make_grid(size)
    s, a = np.nonzero(mdp.next_state >= 0)
    s, a = s.astype(np.int64), a.astype(np.int64)
    rng = np.random.default_rng(seed)
    return EdgeBatch(s, a, mdp.next_state[s, a], rng.random(len(s)), mdp.rewards[task][s, a],
                     np.ones(len(s), dtype=np.int64))


def edge_rows(model_id: int, batch: EdgeBatch) -> list[tuple[Any, ...]]:
    """``(model_id, src, action, dst, q, reward, visits)`` rows of a batch, for raw SQL."""
    return list(zip([model_id] * len(batch), batch.src.tolist(), batch.action.tolist(),
                    batch.dst.tolist(), batch.q.tolist(), batch.reward.tolist(),
                    batch.visits.tolist(), strict=True))


def _store_env_models(url: str, size: int, tasks: list[str]) -> tuple[Any, list[int]]:
    """Register the grid env and one model per task; returns the env row and model ids."""
    sessions = session_factory(make_engine(url))
    with write_session(sessions) as session:
        env = env_repo.create_env(session, **env_create(make_grid(size)).model_dump())
        ids = [model_repo.create_model(session, env, task=t, algorithm="external", gamma=0.99).id
               for t in tasks]
    return env, ids


def bench_graph(size: int, repeats: int = 3) -> dict[str, Any]:
    """Load two 10^6-edge models and solve: against a raw ``sqlite3`` fetch of the same rows."""
    with tempfile.TemporaryDirectory() as tmp:
        url, path = _sqlite_file(Path(tmp), "graph.db")
        upgrade(url)
        env, ids = _store_env_models(url, size, list(WEIGHTS))
        engine = make_engine(url)
        sessions = session_factory(engine)
        for model_id, (i, task) in zip(ids, enumerate(WEIGHTS), strict=True):
            rows = edge_rows(model_id, _grid_edges(size, task, seed=i))
            with write_session(sessions) as session:
                for k in range(0, len(rows), 50_000):
                    edge_repo.upsert_edges(session, rows[k:k + 50_000])
                model_repo.seal_model(session, session.get_one(Model, model_id))
        n_rows = 2 * len(rows)

        con = sqlite3.connect(path)
        sql = ("SELECT src, action, dst, q, reward, visits FROM edges WHERE model_id = ? "
               "ORDER BY src, action")

        def raw_fetch() -> None:
            for m in ids:
                con.execute(sql, (m,)).fetchall()

        raw_s = median_time(raw_fetch, repeats)
        ours_s = median_time(lambda: load_models(sessions, ids), repeats)
        con.close()
        solved = build_and_solve(sessions, env, ids, repeats)
        engine.dispose()
    return graph_row(size, n_rows, raw_s, ours_s, solved)


def load_models(sessions: sessionmaker[Session], ids: list[int], start: int | None = None
                ) -> int:
    """Load every model's edges as a compose does (with ``start``, only those it reaches);
    returns how many were loaded."""
    with sessions() as session:
        return sum(len(edge_repo.load_edges(session, m, 0.99, start=start)) for m in ids)


def graph_row(size: int, n_rows: int, raw_s: float, load_s: float, solved: dict[str, Any],
              **more: float) -> dict[str, Any]:
    """A graph benchmark's row: the store's load of the models' ``n_rows`` edges in ``load_s``
    against a raw fetch of them in ``raw_s``, ``more``, then ``solved``
    (:func:`build_and_solve`'s) and the grid's optimum."""
    return {
        "W": size,
        "edges_per_model": n_rows // 2,
        "raw_fetch_rows_per_s": n_rows / raw_s,
        "load_rows_per_s": n_rows / load_s,
        "load_vs_raw": raw_s / load_s,
        **more,
        **solved,
        "optimum": 3 * size + 195,
    }


def build_and_solve(
    sessions: sessionmaker[Session], env: Any, ids: list[int], repeats: int
) -> dict[str, Any]:
    """What a compose does with the loaded models: build the graph (timed alone, and with the
    load end to end through ``load_graph``), then solve it with ``exact``."""
    with sessions() as session:
        refs = model_repo.get_model_refs(session, ids)
        terms = [edge_repo.load_edges(session, m, 0.99) for m in ids]
        t0 = time.perf_counter()
        graph = build_graph(terms, env.n_actions, env.start, np.asarray(env.goals, dtype=np.int64))
        build_s = time.perf_counter() - t0
        load_total_s = median_time(
            lambda: load_graph(session, env, [refs[m] for m in ids], env.start), 1)
    objective = Objective((1.0, 1.0), np.asarray(env.goals, dtype=np.int64), env.horizon)
    solution = exact(graph, objective)
    solve_s = median_time(lambda: exact(graph, objective), max(repeats, 5))
    return {
        "build_graph_ms": build_s * 1000,
        "load_and_build_ms": load_total_s * 1000,
        "solve_ms": solve_s * 1000,
        "return": solution.ret,
    }


def bench_ingest(size: int, repeats: int = 3, batch: int = 20_000) -> dict[str, Any]:
    """One worker over HTTP against a raw ``sqlite3`` ``executemany`` of the same rows."""
    edges = _grid_edges(size, "path", seed=0)
    bodies = [part.to_ndjson() for part in edges.chunks(batch)]
    http_times, raw_times = [], []
    upsert = edge_repo.upsert_statement("?")  # the service's own statement, on raw sqlite3
    with tempfile.TemporaryDirectory() as tmp:
        url, path = _sqlite_file(Path(tmp), "ingest.db")
        upgrade(url)
        _, ids = _store_env_models(url, size, ["path"] * (2 * repeats))
        with running_server(url) as base, Client(base) as client:
            for r in range(repeats):
                http_id, raw_id = ids[2 * r], ids[2 * r + 1]
                t0 = time.perf_counter()
                for body in bodies:
                    client.post_edges(http_id, body)
                http_times.append(time.perf_counter() - t0)
                rows = edge_rows(raw_id, edges)
                con = sqlite3.connect(path, isolation_level=None)
                con.execute("PRAGMA synchronous=NORMAL")
                t0 = time.perf_counter()
                for k in range(0, len(rows), batch):
                    con.execute("BEGIN IMMEDIATE")
                    con.executemany(upsert, rows[k:k + batch])
                    con.execute("COMMIT")
                raw_times.append(time.perf_counter() - t0)
                con.close()
    http_s, raw_s = statistics.median(http_times), statistics.median(raw_times)
    return {
        "W": size,
        "edges": len(edges),
        "batch_lines": batch,
        "http_rows_per_s": len(edges) / http_s,
        "raw_executemany_rows_per_s": len(edges) / raw_s,
        "http_vs_raw": raw_s / http_s,
    }


def markdown_table(rows: list[dict[str, Any]]) -> str:
    keys = list(rows[0])
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
        return str(v)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)
