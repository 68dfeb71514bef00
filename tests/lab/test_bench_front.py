"""``qstore bench front``'s measures, small: one batch compose and the same vectors composed one
by one give the same answers, and ``--pql``'s run holds what it reports (the ratios themselves
are the benchmark's)."""

from __future__ import annotations

import pytest

from qstore_lab import bench_front


def test_the_batch_and_the_singles_agree() -> None:
    row = bench_front.bench_batch(size=4, vectors=30, repeats=1)
    assert row["answers_equal"] is True
    assert row["vectors"] == 30 and row["terms"] == len(bench_front.BATCH_TASKS)
    assert row["batch_ms"] > 0 and row["singles_ms"] > 0


def test_pql_against_the_exact_fronts_of_what_it_recorded() -> None:
    # morl-baselines' Pareto Q-Learning (the extra 'pql', morl-baselines --no-deps) trains
    # inside the recording wrapper; POST /front then solves the edges it recorded
    pytest.importorskip("morl_baselines", reason="morl-baselines is not installed")
    from qstore_lab.bench_pql import bench_pql, missing_pql

    assert missing_pql() is None
    row = bench_pql(budget=30_000)
    assert row["published_points"] == 10 and row["published_hv"] == pytest.approx(1155.0)
    assert 0 < row["recorded_edges"] <= 4 * 144 and row["pql_steps"] <= 30_000
    # no achievable front beats the published one; qstore's is exact over what PQL saw, so
    # once PQL has found the whole front, its recorded edges hold it and qstore returns it
    assert row["pql_hv"] <= row["published_hv"] + 1e-9
    assert row["qstore_pareto_hv"] <= row["published_hv"] + 1e-9
    if row["pql_reached"]:
        assert row["qstore_equals_published"] is True
        assert row["qstore_pareto_hv"] == pytest.approx(row["published_hv"])
    assert row["qstore_ccs_points"] <= row["qstore_pareto_points"]
