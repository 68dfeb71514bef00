"""``qstore bench scale`` as a smoke test at a small size, on both databases: every step runs
in its own process, the snapshots serve the compose, and its answer is the one the same edges
give in memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.graph import build_graph
from app.solvers import Objective, exact
from qstore_lab import bench_scale


def in_memory_return(shape: str, edges: int) -> float:
    g = bench_scale.grid(shape, edges)
    terms = [bench_scale.term(g, seed) for seed in (1, 2)]
    graph = build_graph([t.model_edges(1.0) for t in terms], g["n_actions"], 0,
                        np.array([g["goal"]]))
    return exact(graph, Objective((1.0, 1.0), np.array([g["goal"]]), g["horizon"])).ret


def test_bench_scale_quick(databases, tmp_path) -> None:
    kind = databases.kind  # the PostgreSQL half skips (or fails under CI) without a server
    # a shape on each database: every step is a fresh process, which takes seconds to start
    shape = "dag" if kind == "sqlite" else "cycles"
    rows = bench_scale.run_scale(quick=True, kinds=[kind], sizes=(2_000,), shapes=(shape,))
    assert [(r["database"], r["shape"]) for r in rows] == [(kind, shape)]
    for r in rows:
        assert r["return"] == in_memory_return(r["shape"], 2_000)
        assert r["graph_edges"] > 0 and r["edges_per_term"] > 1_500
        for key in ("http_20000_rows_per_s", "raw_50000_rows_per_s", "http_vs_raw_50000",
                    "raw_rows_per_s", "seal_s", "read_rows_s", "load_s",
                    "build_s", "solve_s", "warm_s", "snapshot_bytes_s", "numpy_pass_s"):
            assert r[key] > 0, key
        assert r["peak_rss_mb"] >= r["baseline_rss_mb"] > 0
        # a ratio of two measured times, so positive and finite (a zero, NaN or inf would be a
        # step not timed); no bound above: at 2 000 edges a compose takes milliseconds, and
        # starting two threads or forking two processes on a loaded machine can take ten times
        # that, so any upper bound here would time the machine (targets live in the bench)
        for ratio in ("concurrent_vs_sequential", "processes_vs_sequential"):
            assert r[ratio] > 0 and math.isfinite(r[ratio]), ratio
    bench_scale.plot(rows, tmp_path / "scale.png")
    assert (tmp_path / "scale.png").stat().st_size > 10_000
    assert "| db | shape |" in bench_scale.table(rows)


@pytest.mark.parametrize("choice", [{"sizes": "10000,x"}, {"sizes": "2"}, {"shapes": "dag,tree"},
                                    {"databases": "mysql"}])
def test_bench_scale_refuses_a_choice_it_has_not(choice: dict[str, str], tmp_path) -> None:
    with pytest.raises(SystemExit, match=r"^--"):
        bench_scale.run_bench_scale(False, str(tmp_path), **choice)
