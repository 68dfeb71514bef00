"""The lab's two entry points, ``qstore bench`` and ``qstore reproduce``: which benchmarks or
parts of the paper's experiments run, in what order, and where their results go.

Each benchmark and each part is a module of its own that imports the shared helpers of
:mod:`qstore_lab.bench` or :mod:`qstore_lab.reproduce`; only this module imports them all, so
no module of the lab imports itself back.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qstore_lab import bench_front, bench_latency, bench_postgres, bench_vector
from qstore_lab.bench import bench_compose, bench_graph, bench_ingest, markdown_table
from qstore_lab.reproduce import run_grid

BENCHES = ("all", "compose", "graph", "ingest", "latency", "vector", "front", "scale",
           "partitions", "import", "stochastic", "explore")
"""The same names as ``app.cli.lab.BENCHES`` (a test keeps them equal)."""
"""What ``run_bench`` runs; ``graph`` and ``ingest`` include PostgreSQL when it is reachable
(``QSTORE_BENCH_POSTGRES_URL``), ``latency`` and ``scale`` run on both databases, ``vector`` on
SQLite and, when it is reachable, PostgreSQL, ``partitions`` on PostgreSQL. ``all`` is every
one but ``scale`` (hours at its full sizes), ``partitions`` and ``explore`` (an hour: env
steps to the exact front, :mod:`qstore_lab.bench_explore`), which run only when named;
``import`` needs the extra ``gym`` (``all`` skips it without)."""


def run_bench(which: str, out_dir: str = "bench/results", quick: bool = False,
              pql: bool = False, scale: dict[str, str | None] | None = None) -> None:
    """``pql``: with ``front``, also against morl-baselines' Pareto Q-Learning. ``scale``:
    ``scale``'s ``sizes``, ``shapes`` and ``databases``, each a comma-separated list or
    ``None`` for its default."""
    if which != "scale" and scale and any(scale.values()):
        raise SystemExit("--sizes, --shapes and --databases go with qstore bench scale")
    if pql:
        from qstore_lab.bench_pql import missing_pql

        if which not in ("front", "all"):
            raise SystemExit("--pql goes with qstore bench front")
        problem = missing_pql()
        if problem is not None:
            raise SystemExit(f"{problem}: qstore bench front --pql needs it")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict[str, Any]]] = {}
    postgres_problem = bench_postgres.unreachable()
    if postgres_problem is not None and which in ("all", "graph", "ingest", "vector"):
        print(f"{postgres_problem}: the PostgreSQL benchmarks are skipped", flush=True)
    if which in ("all", "compose"):
        print("compose vs training from scratch ...", flush=True)
        results["compose"] = bench_compose([4, 8] if quick else [4, 8, 16, 32])
    if which in ("all", "graph"):
        print("graph load and solve at 10^6 edges per model ...", flush=True)
        results["graph"] = [bench_graph(60 if quick else 707)]
        if postgres_problem is None:
            print("graph load from PostgreSQL vs raw psycopg fetch ...", flush=True)
            results["graph_postgres"] = [bench_postgres.bench_graph_postgres(
                60 if quick else 707)]
    if which in ("all", "ingest"):
        print("ingest over HTTP vs raw executemany ...", flush=True)
        results["ingest"] = [bench_ingest(60 if quick else 400)]
        print("8 concurrent workers into SQLite ...", flush=True)
        results["ingest_sqlite_concurrent"] = [bench_postgres.bench_ingest_sqlite_concurrent(
            60 if quick else 400)]
        if postgres_problem is None:
            print("ingest over HTTP into PostgreSQL vs raw psycopg COPY ...", flush=True)
            results["ingest_postgres"] = [bench_postgres.bench_ingest_postgres(
                60 if quick else 400, repeats=1 if quick else 3)]
    if which == "scale":
        from qstore_lab.bench_scale import run_bench_scale

        run_bench_scale(quick, out_dir, **(scale or {}))
        return
    if which == "partitions":
        from qstore_lab.bench_partitions import bench_partitions

        if postgres_problem is not None:
            raise SystemExit(f"{postgres_problem}: qstore bench partitions needs PostgreSQL")
        results["partitions"] = bench_partitions(10_000 if quick else 1_000_000,
                                                 rounds=1 if quick else 2)
    if which in ("all", "import"):
        from qstore_lab.bench_import import bench_import, missing_extra

        if missing_extra() is not None and which == "all":
            print(f"{missing_extra()}: the import benchmark is skipped", flush=True)
        else:
            print("importing Gymnasium / MO-Gymnasium envs (states enumerated per second) ...",
                  flush=True)
            results["import"] = bench_import(quick)
    if which in ("all", "latency"):
        print("compose latency under load ...", flush=True)
        results["latency"] = bench_latency.bench_latency(
            sizes=(8, 40) if quick else (8, 317),
            requests={8: 400, 40: 200} if quick else None)
        print("GET /health during a compose at QSTORE_MAX_SOLVE_WORK, and two at once ...",
              flush=True)
        results["health_during_compose"] = bench_latency.bench_health(
            2_000 if quick else bench_latency.HEAVY_EDGES)
    if which in ("all", "vector"):
        print("bytes per edge: one k-component model vs k one-reward models ...", flush=True)
        results["vector"] = bench_vector.bench_vector(40 if quick else 300,
                                                      postgres=postgres_problem is None)
    if which in ("all", "front"):
        print("fronts of MO-Gymnasium envs in-process ...", flush=True)
        missing = bench_front.missing_extra()
        if missing is None:
            results["front"] = bench_front.bench_fronts(repeats=3 if quick else 7)
        else:
            print(f"{missing}: the MO-Gymnasium fronts are skipped", flush=True)
        print("1 000 weight vectors: one batch compose vs single composes over HTTP ...",
              flush=True)
        results["front_batch"] = [bench_front.bench_batch(vectors=200 if quick else 1000,
                                                          repeats=3 if quick else 7)]
        if pql:
            from qstore_lab.bench_pql import ENVS, bench_pql

            print("Pareto Q-Learning (morl-baselines) vs the exact fronts of what it recorded "
                  "...", flush=True)
            results["front_pql"] = [bench_pql(env_id, kwargs, ref,
                                              budget=50_000 if quick else 200_000)
                                    for env_id, kwargs, ref in ENVS]
    if which in ("all", "stochastic"):
        from qstore_lab.bench_stochastic import bench_stochastic

        print("stochastic vs deterministic compose on the same states ...", flush=True)
        results["stochastic"] = bench_stochastic(5_000 if quick else 20_000,
                                                 repeats=3 if quick else 7)
    if which == "explore":
        from qstore_lab.bench_explore import bench_explore

        print("env steps to the exact front: cover, random, Pareto Q-Learning ...", flush=True)
        results["explore"], runs = bench_explore(quick, out / "explore.png")
        (out / "explore_runs.json").write_text(json.dumps(runs) + "\n")
    for name, rows in results.items():
        (out / f"{name}.json").write_text(json.dumps(rows, indent=2) + "\n")
        print(f"\n## {name}\n\n{markdown_table(rows)}")
    print(f"\nresults in {out}/")


PARTS = ("grid", "query", "dqn", "stochastic")
"""What ``qstore reproduce`` runs: Grid World (RQ1–RQ4, :mod:`qstore_lab.reproduce`), Query
Refinement (RQ1–RQ3, :mod:`qstore_lab.reproduce_query`), DQN (Figs. 7, 11,
:mod:`qstore_lab.reproduce_dqn`, only with the extra ``deep``) and stochastic envs
(regret on the true ``P``, :mod:`qstore_lab.reproduce_stochastic`; FrozenLake needs the
extra ``gym``)."""
DQN_SKIPPED = ("DQN experiments skipped: stable-baselines3 is not installed "
               "(pip install -e \".[deep]\")")


def run_reproduce(out_dir: str, quick: bool = False, parts: Sequence[str] = PARTS) -> Path:
    """Run ``parts`` into ``out_dir``: CSVs, PNGs and ``summary.md`` (also printed)."""
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ValueError(f"unknown parts {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_grid(out, quick) if "grid" in parts else "# qstore reproduce: summary\n"
    if "query" in parts:
        from qstore_lab.reproduce_query import run_query

        summary += run_query(out, quick)
    if "dqn" in parts:
        from qstore_lab import reproduce_dqn

        if reproduce_dqn.available():
            summary += reproduce_dqn.run_dqn(out, quick)
        else:
            print(DQN_SKIPPED)
            summary += f"\n# Deep RL\n\n{DQN_SKIPPED}.\n"
    if "stochastic" in parts:
        from qstore_lab.reproduce_stochastic import run_stochastic

        summary += run_stochastic(out, quick)
    (out / "summary.md").write_text(summary)
    print(summary)
    return out
