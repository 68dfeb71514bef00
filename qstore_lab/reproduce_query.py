"""``qstore reproduce``, Query Refinement (paper §5.1.1 "Query"): RQ1–RQ3 with Q-learning and
SARSA, by |S| = 2^|X| = 128 … 2048 (7..11 keywords,
:func:`app.envs.kinds.query.model.features_for`).

The same protocol as the grid's (:func:`qstore_lab.reproduce.quality_rows`): train the
``closeness`` and ``coverage`` sources with the paper's hyperparameters, build the graph, run
every solver, train from scratch on the composed reward (the ground truth for recall).

Two ε schedules, each row saying which (``epsilon_decay``): the paper's 0.99 per episode, and
0.998. With 0.99 the sources explore too little here: each records ~75% of the edges in reach
and the two share ~60% of them, a composition can only use edges both recorded (no composed
reward exists elsewhere), and training from scratch explores on its own — so composing can lose
to scratch (the full run: ``exact`` 80–95% recall by |S|, a few runs with no shared path to a
goal at all), while ``exact`` is still optimal over the stored graph. With 0.998 (what
``qstore demo --env query`` uses) the sources share enough: ``exact`` has 100% recall.

Two action graphs (``graph``): the default ``add-change`` with wrap-around, which has cycles
(``ex-nonzero-discount`` refuses it: its BackTrackDAG needs an order of resolution), and the
same actions without wrap-around (``-fwd``), a DAG, on which ``ex-nonzero-discount`` runs and
its pruning is measured (RQ3).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from app.core.mdp import TabularMDP
from app.rl.agents import Algorithm, TabularConfig
from qstore_lab.reproduce import (
    Row,
    line_plot,
    pruning_rows,
    quality_rows,
    recall_table,
    write_csv,
)

TASKS = ("closeness", "coverage")
GRAPHS = ("cyclic", "dag")
"""``cyclic``: add-change with wrap-around (the default env); ``dag``: without (``-fwd``)."""


@dataclass(frozen=True)
class QueryScale:
    features: tuple[int, ...]
    """Keyword counts |X| (|S| = 2^|X|)."""
    seeds: tuple[int, ...]
    algorithms: tuple[Algorithm, ...]
    decays: tuple[float, ...]
    """ε decays per episode: the paper's 0.99 and a slower one."""
    gammas: tuple[float, ...]
    """Training discounts for the pruning experiment."""
    episodes: int = 1000


QUERY_FULL = QueryScale(features=(7, 8, 9, 10, 11), seeds=tuple(range(10)),
                        algorithms=("q-learning", "sarsa"), decays=(0.99, 0.998),
                        gammas=(0.0, 0.99))
QUERY_QUICK = QueryScale(features=(7, 8), seeds=(0,), algorithms=("q-learning", "sarsa"),
                         decays=(0.99, 0.998), gammas=(0.99,))
WEIGHTS = ((2.0, 3.0), (0.5, 1.0))


def query_env(n: int, graph: str = "cyclic") -> TabularMDP:
    from app.envs.kinds.query.model import features_for
    from app.envs.registry import build

    return build("query", {"features": features_for(n), "wrap": graph == "cyclic"}).mdp


def _extra(mdp: TabularMDP, n: int, graph: str, decay: float) -> Row:
    return {"env": mdp.name, "features": n, "states": mdp.n_states, "graph": graph,
            "epsilon_decay": decay}


def query_rq1(scale: QueryScale, bar: tqdm[Any]) -> list[Row]:
    """Recall, return, regret and speed-up by |S|, both graphs, both decays."""
    rows: list[Row] = []
    for n in scale.features:
        for graph in GRAPHS:
            mdp = query_env(n, graph)
            for decay in scale.decays:
                for algorithm in scale.algorithms:
                    for seed in scale.seeds:
                        config = TabularConfig(algorithm=algorithm, seed=seed,
                                               episodes=scale.episodes, epsilon_decay=decay)
                        rows += quality_rows(mdp, TASKS, [1.0, 1.0], config,
                                             extra=_extra(mdp, n, graph, decay))
                        bar.update(1)
    return rows


def query_rq2(scale: QueryScale, bar: tqdm[Any]) -> list[Row]:
    """Weights (2, 3) and (0.5, 1) on the default |S| = 128."""
    n = scale.features[0]
    mdp = query_env(n)
    rows: list[Row] = []
    for alpha, beta in WEIGHTS:
        for decay in scale.decays:
            for algorithm in scale.algorithms:
                for seed in scale.seeds:
                    config = TabularConfig(algorithm=algorithm, seed=seed,
                                           episodes=scale.episodes, epsilon_decay=decay)
                    rows += quality_rows(mdp, TASKS, [alpha, beta], config,
                                         extra={**_extra(mdp, n, "cyclic", decay),
                                                "weights": f"({alpha:g}, {beta:g})"})
                    bar.update(1)
    return rows


def query_rq3_pruning(scale: QueryScale, bar: tqdm[Any]) -> list[Row]:
    """ex-nonzero-discount's pruning on the DAG graph, by |S| and training γ, with stored and
    with inferred rewards."""
    rows: list[Row] = []
    for n in scale.features:
        mdp = query_env(n, "dag")
        for gamma in scale.gammas:
            for seed in scale.seeds:
                decay = scale.decays[-1]
                config = TabularConfig(gamma=gamma, seed=seed, episodes=scale.episodes,
                                       epsilon_decay=decay)
                rows += pruning_rows(mdp, TASKS, config, {**_extra(mdp, n, "dag", decay),
                                                          "gamma": gamma, "seed": seed})
                bar.update(1)
    return rows


def runs(scale: QueryScale) -> int:
    per = len(scale.decays) * len(scale.algorithms) * len(scale.seeds)
    return (len(scale.features) * len(GRAPHS) * per + len(WEIGHTS) * per
            + len(scale.features) * len(scale.gammas) * len(scale.seeds))


def run_query(out: Path, quick: bool) -> str:
    """Run the Query experiments into ``out``; returns the summary's Markdown."""
    scale = QUERY_QUICK if quick else QUERY_FULL
    with tqdm(total=runs(scale), desc="reproduce query", unit="run") as bar:
        quality = query_rq1(scale, bar)
        weighted = query_rq2(scale, bar)
        pruning = query_rq3_pruning(scale, bar)
    write_csv(out / "query_rq1_quality_fig6_fig8.csv", quality)
    write_csv(out / "query_rq2_weights_fig9_fig10.csv", weighted)
    write_csv(out / "query_rq3_pruning_fig14.csv", pruning)
    for decay in scale.decays:
        for algorithm in scale.algorithms:
            def mine(r: Row, a: str = algorithm, d: float = decay) -> bool:
                return bool(r["algorithm"] == a and r["epsilon_decay"] == d
                            and r["graph"] == "cyclic")
            tag = f"{algorithm}_decay{decay:g}"
            line_plot(out / f"query_rq1_recall_{tag}.png", quality, "states", "recall",
                      "solver", f"Query RQ1 recall vs scratch ({algorithm}, ε decay {decay:g})",
                      "recall", mine)
            line_plot(out / f"query_rq1_reward_{tag}.png", quality, "states", "return",
                      "solver", f"Query RQ1 closeness + coverage ({algorithm}, ε decay "
                      f"{decay:g})", "return", mine)

    def dag(r: Row) -> bool:
        return bool(r["graph"] == "dag")

    line_plot(out / "query_rq1_recall_dag.png", quality, "states", "recall", "solver",
              "Query RQ1 recall vs scratch, DAG graph (-fwd), all runs", "recall", dag)
    line_plot(out / "query_rq3_speedup.png", quality, "states", "speedup", "solver",
              "Query RQ3 speed-up over training from scratch, by |S|", "speed-up (×)",
              logy=True)
    line_plot(out / "query_rq3_pruning.png", pruning, "states", "pruned_pct", "rewards",
              "Query RQ3 ex-nonzero-discount pruning % (DAG graph), by |S|", "pruned %")
    return summarize_query(quality, weighted, pruning)


def _failures(rows: Sequence[Row]) -> str:
    """`` (2 no path, 1 refused)``: runs where the solver found no path or refused."""
    no_path = sum(1 for r in rows if r["error"] == "NoPathError")
    refused = sum(1 for r in rows if r["error"] and r["error"] != "NoPathError")
    parts = [f"{no_path} no path"] * bool(no_path) + [f"{refused} refused"] * bool(refused)
    return f" ({', '.join(parts)})" if parts else ""


def _speedups(rows: Sequence[Row], solver: str = "exact") -> str:
    vals = [r["speedup"] for r in rows if r["solver"] == solver and r["speedup"]
            and math.isfinite(r["speedup"])]
    return f"{min(vals):,.1f}× – {max(vals):,.1f}× (median {statistics.median(vals):,.1f}×)" \
        if vals else "–"


def summarize_query(quality: list[Row], weighted: list[Row], pruning: list[Row]) -> str:
    out = ["", "# Query Refinement (closeness + coverage)", "",
           "Sources and scratch: the paper's α = 0.1, γ = 0.99, 1000 episodes, ε from 1 to "
           "0.01, with ε decay 0.99 (the paper's) and 0.998 per episode; `epsilon_decay` in "
           "the CSVs. With 0.99 the sources share too few edges for a composition to always "
           "match training from scratch on the sum, which explores on its own: composing over "
           "what was stored can then lose to scratch, exact included (still optimal over the "
           "stored graph). Recall below counts a run as a hit when the solver reaches a goal "
           "with a return ≥ scratch's (any return, if scratch reaches none). `no path`: no "
           "path to a goal over the edges both sources recorded; `refused`: "
           "ex-nonzero-discount refuses a graph with cycles, or its enumeration budget ran "
           "out (paper: 100% for its exact solvers on Query)."]
    for graph, title in (("cyclic", "add-change with wrap-around (has cycles)"),
                         ("dag", "add-change without wrap-around (a DAG)")):
        for decay in sorted({r["epsilon_decay"] for r in quality}):
            rows = [r for r in quality if r["graph"] == graph and r["epsilon_decay"] == decay]
            if rows:
                out += ["", f"## RQ1 recall by |S|: {title}, ε decay {decay:g}", ""]
                out += recall_table(rows, "states", "|S|", _failures)
    for decay in sorted({r["epsilon_decay"] for r in weighted}):
        rows = [r for r in weighted if r["epsilon_decay"] == decay]
        out += ["", f"## RQ2 recall with weights (|S| = {rows[0]['states']}), ε decay "
                f"{decay:g}", ""]
        out += recall_table(rows, "weights", note=_failures)
    out += ["", "## RQ3", ""]
    for decay in sorted({r["epsilon_decay"] for r in quality}):
        rows = [r for r in quality if r["epsilon_decay"] == decay]
        out.append(f"- ε decay {decay:g}: exact speed-up over training from scratch "
                   f"{_speedups(rows)} (paper: > 3× on Query)")
    for mode in ("stored", "inferred"):
        vals = [r["pruned_pct"] for r in pruning if r["rewards"] == mode
                and r["pruned_pct"] is not None]
        failed = sum(1 for r in pruning if r["rewards"] == mode and r["error"])
        if vals or failed:
            mean = f"mean {statistics.fmean(vals):.1f}%" if vals else "no run finished"
            out.append(f"- ex-nonzero-discount pruning on the DAG graph with {mode} rewards: "
                       f"{mean}" + (f" ({failed} runs refused)" if failed else "")
                       + " (paper: ≈ 8%)")
    return "\n".join(out) + "\n"


__all__ = ["QUERY_FULL", "QUERY_QUICK", "QueryScale", "run_query", "summarize_query"]
