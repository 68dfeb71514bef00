"""``qstore reproduce --quick``, end to end as a user runs it (a subprocess of the installed
console script): every CSV with its columns, the exact solvers' recall on the grid, valid PNGs,
the summary; the DQN part runs when the extra ``deep`` is installed and says it skipped
otherwise. The run must stay within its budget (3 minutes)."""

from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.envs.kinds.query.embeddings import CACHE_DIR_ENV
from qstore_lab import reproduce_dqn
from qstore_lab.reproduce_dqn import available
from qstore_lab.run import run_reproduce

QSTORE = Path(sys.executable).with_name("qstore")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BUDGET_S = 180
HAS_DEEP = available()
QUALITY = {"solver", "return", "reached_goal", "solve_s", "error", "scratch_return",
           "scratch_reached_goal", "recall", "optimum", "regret", "scratch_s", "speedup",
           "algorithm", "seed"}
CSVS = {
    "rq1_quality_fig6_fig8.csv": QUALITY | {"W"},
    "rq2_weights_fig9_fig10.csv": QUALITY | {"W", "weights"},
    "rq2_rq3_terms_fig13_fig12.csv": QUALITY | {"W", "m"},
    "rq3_pruning_fig14.csv": {"W", "gamma", "seed", "rewards", "pruned_pct"},
    "rq3_greedy_k_fig15.csv": {"W", "moves", "seed", "k", "return", "solve_s"},
    "rq4_build_memory_fig16_fig17.csv": {"W", "tasks", "build_graph_s", "stored_graph_mb",
                                         "q_tables_mb"},
    "query_rq1_quality_fig6_fig8.csv": QUALITY | {"env", "features", "states", "graph",
                                                  "epsilon_decay"},
    "query_rq2_weights_fig9_fig10.csv": QUALITY | {"env", "states", "weights", "epsilon_decay"},
    "query_rq3_pruning_fig14.csv": {"env", "states", "gamma", "seed", "rewards", "pruned_pct",
                                    "epsilon_decay"},
    "stochastic_regret.csv": {"env", "seed", "episodes", "env_steps", "optimum", "edges",
                              "solver", "value", "regret", "seconds", "speedup", "min_visits",
                              "error"},
}
DQN_CSVS = {
    "dqn_recall_fig7_fig11.csv": {"app", "env", "size", "states", "seed", "weights", "edges",
                                  "label", "solver", "return", "reached_goal", "recall",
                                  "scratch_return", "scratch_reached_goal", "optimum",
                                  "regret", "speedup", "timesteps"},
    "dqn_training.csv": {"app", "env", "seed", "model", "timesteps", "train_s",
                         "random_return", "greedy_return_before", "greedy_return_after",
                         "reached_goal_after", "optimum", "buffer_transitions"},
    "dqn_learning_curves.csv": {"app", "env", "seed", "model", "kind", "timestep", "episode",
                                "return"},
}


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, str, float]:
    out = tmp_path_factory.mktemp("reproduce")
    cache = tmp_path_factory.mktemp("qstore-cache")
    t0 = time.perf_counter()
    completed = subprocess.run(
        [str(QSTORE), "reproduce", "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=2 * BUDGET_S, check=False,
        env={**os.environ, CACHE_DIR_ENV: str(cache)},
    )
    seconds = time.perf_counter() - t0
    assert completed.returncode == 0, completed.stderr[-4000:]
    return out, completed.stdout, seconds


def test_it_stays_within_its_budget(run) -> None:
    _, _, seconds = run
    assert seconds < BUDGET_S


@pytest.mark.parametrize("name", sorted(CSVS))
def test_every_csv_has_its_columns(run, name) -> None:
    out, _, _ = run
    rows = read(out / name)
    assert rows, name
    assert set(rows[0]) >= CSVS[name]


def test_exact_solvers_have_full_recall_on_the_grid(run) -> None:
    out, _, _ = run
    rows = read(out / "rq1_quality_fig6_fig8.csv")
    for solver in ("exact", "ex-nonzero-discount"):
        mine = [r for r in rows if r["solver"] == solver]
        assert mine and all(r["recall"] == "1" for r in mine), solver
    weighted = read(out / "rq2_weights_fig9_fig10.csv")
    assert all(r["recall"] == "1" for r in weighted if r["solver"] == "ex-nonzero-discount")


def test_query_runs_both_decays_and_both_graphs(run) -> None:
    out, _, _ = run
    rows = read(out / "query_rq1_quality_fig6_fig8.csv")
    assert {r["epsilon_decay"] for r in rows} == {"0.99", "0.998"}
    assert {r["graph"] for r in rows} == {"cyclic", "dag"}
    assert {r["states"] for r in rows} == {"128", "256"}
    # ex-nonzero-discount refuses the cyclic graph, and says why
    cyclic = [r for r in rows if r["solver"] == "ex-nonzero-discount" and r["graph"] == "cyclic"]
    assert cyclic and all(r["error"] == "SolverLimitError" for r in cyclic)
    # exact never returns less than the env's optimum allows, nor more
    for r in rows:
        if r["solver"] == "exact" and r["reached_goal"] == "True":
            assert float(r["return"]) <= float(r["optimum"]) + 1e-9


def test_stochastic_regret_drops_with_more_episodes(run) -> None:
    out, _, _ = run
    rows = read(out / "stochastic_regret.csv")
    lake = {(r["solver"], int(r["episodes"])): float(r["regret"]) for r in rows
            if r["env"] == "frozenlake-4x4"}
    if importlib.util.find_spec("gymnasium") is None:
        assert not lake and any(r["env"] == "grid-6-slip0.1" for r in rows)
        pytest.skip("FrozenLake needs the extra 'gym': only the slip grid ran")
    assert {s for s, _ in lake} == {"exact", "gpi", "transfer", "scratch"}
    few, many = sorted({n for _, n in lake})
    assert lake["exact", many] < 0.5 * lake["exact", few]  # regret on the env's true P
    assert all(float(r["regret"]) >= -1e-9 for r in rows if r["error"] == "")
    for png in ("stochastic_regret_frozenlake-4x4.png", "stochastic_speedup_grid-6-slip0.1.png"):
        assert (out / png).read_bytes().startswith(PNG_MAGIC)


def test_every_png_is_a_png(run) -> None:
    out, _, _ = run
    pngs = sorted(out.rglob("*.png"))
    assert len(pngs) >= 20
    for png in pngs:
        data = png.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000, png


def test_the_summary(run) -> None:
    out, stdout, _ = run
    summary = (out / "summary.md").read_text()
    assert summary.startswith("# qstore reproduce: summary")
    assert "# Query Refinement" in summary and "ε decay 0.99" in summary
    assert "# Deep RL" in summary
    assert summary.strip() in stdout


@pytest.mark.skipif(not HAS_DEEP, reason="the extra 'deep' is not installed")
def test_dqn_part(run) -> None:
    out, _, _ = run
    for name, columns in DQN_CSVS.items():
        rows = read(out / name)
        assert rows and set(rows[0]) >= columns, name
    recall = read(out / "dqn_recall_fig7_fig11.csv")
    assert {r["app"] for r in recall} == {"grid", "query"}
    assert {r["solver"] for r in recall} == {"dqn-greedy", "exact"}
    # exact over every available edge with the env's rewards is the env's optimum: it is
    # never below the DQN trained from scratch
    for r in recall:
        if r["solver"] == "exact" and r["edges"] == "available":
            assert r["recall"] == "1"
            assert float(r["return"]) == pytest.approx(float(r["optimum"]))
    trainings = read(out / "dqn_training.csv")
    assert all(int(r["buffer_transitions"]) == int(r["timesteps"]) for r in trainings)
    assert (out / "dqn_learning_curves.png").read_bytes()[:8] == PNG_MAGIC
    assert any((out / "dqn_curves").glob("*.png"))


@pytest.mark.skipif(HAS_DEEP, reason="the extra 'deep' is installed: the DQN part ran")
def test_without_deep_the_dqn_part_says_it_skipped(run) -> None:
    out, stdout, _ = run
    assert "DQN experiments skipped" in stdout
    assert "DQN experiments skipped" in (out / "summary.md").read_text()
    assert not (out / "dqn_recall_fig7_fig11.csv").exists()


def test_the_dqn_part_is_skipped_with_a_message_when_deep_is_missing(tmp_path, monkeypatch,
                                                                     capsys) -> None:
    monkeypatch.setattr(reproduce_dqn, "available", lambda: False)
    run_reproduce(str(tmp_path), quick=True, parts=["dqn"])
    out = capsys.readouterr().out
    assert "DQN experiments skipped: stable-baselines3 is not installed" in out
    summary = (tmp_path / "summary.md").read_text()
    assert summary.startswith("# qstore reproduce: summary") and "skipped" in summary
    assert list(tmp_path.iterdir()) == [tmp_path / "summary.md"]


def test_unknown_parts_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown parts"):
        run_reproduce(str(tmp_path), quick=True, parts=["grid", "atari"])
