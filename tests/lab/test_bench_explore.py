"""``qstore bench explore --quick``: its runs hold what the table reports (the step counts
themselves are the benchmark's)."""

from __future__ import annotations

from itertools import pairwise

import pytest

pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")

from qstore_lab import bench_explore


def test_quick_bench_explore(tmp_path) -> None:
    rows, runs = bench_explore.bench_explore(quick=True, out_png=tmp_path / "explore.png")
    assert (tmp_path / "explore.png").stat().st_size > 10_000
    by = {(r["env"], r["explorer"]): r for r in rows}
    assert {env for env, _ in by} == set(bench_explore.QUICK)
    for run in runs:
        steps, scores = run["curve"]
        assert steps == sorted(steps) and steps[-1] == run["steps"]
        # more edges only add paths: the front's hypervolume never falls
        assert all(a <= b + 1e-12 for a, b in pairwise(scores)), run
        # fruit tree pays float32 rewards: the same front's hypervolume within 1e-6
        assert (run["steps_to_front"] is not None) == (scores[-1] >= 1 - 1e-6)
        assert run["steps"] <= bench_explore.QUICK_BUDGET
    for env in bench_explore.QUICK:
        cover = by[env, "cover"]
        assert cover["reached"] == "1/1" and cover["final_score"] == pytest.approx(1.0, rel=1e-6)
        for other in ("random", "pql"):
            if (env, other) in by:
                assert by[env, other]["vs_cover"] > 1.0  # cover needed fewer steps
    # fruit tree at depth 5: one episode per leaf (32 of 5 steps) is the least there is
    assert by["fruit-tree-5", "cover"]["steps_to_front"] <= 2**5 * 5
