"""``qstore bench front``'s batch measure on a small batch: one batch compose and the same
vectors composed one by one give the same answers (the ratio itself is the benchmark's)."""

from __future__ import annotations

from app.experiments import bench_front


def test_the_batch_and_the_singles_agree() -> None:
    row = bench_front.bench_batch(size=4, vectors=30, repeats=1)
    assert row["answers_equal"] is True
    assert row["vectors"] == 30 and row["terms"] == len(bench_front.BATCH_TASKS)
    assert row["batch_ms"] > 0 and row["singles_ms"] > 0
