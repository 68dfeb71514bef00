"""``qstore reproduce``: the paper's experiments (§5) on Grid World, as CSV files and plots
(Query Refinement: :mod:`qstore_lab.reproduce_query`; DQN:
:mod:`qstore_lab.reproduce_dqn`; :func:`qstore_lab.run.run_reproduce` runs all three), and
the helpers the other parts share.

Every run trains the source models with the paper's hyperparameters (recording their edges as
a worker would), builds the graph, runs every solver on it, and trains from scratch on the
composed reward — the paper's OriginalImpl and the ground truth for recall. It adds what the
paper lacks: regret against the env's true optimum.

- RQ1 quality (Figs. 6, 8): recall and cumulative reward by W, Q-learning and SARSA.
- RQ2 generality (Figs. 9, 10, 13): weights (2, 3) and (0.5, 1); m = 2..6 terms.
- RQ3 speed-up and pruning (Figs. 12, 14, 15): speed-up by W and by m; pruning % of
  ``ex-nonzero-discount`` by W and γ, with stored and with inferred rewards; greedy-k's time
  and reward against k.
- RQ4 (Figs. 16, 17): time to build the graph and its memory against the number of tasks.

Solver times are in-process (the solver on the built graph), as ``qstore bench`` reports.
"""

from __future__ import annotations

import csv
import math
import statistics
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from app.core.graph import Graph, ModelEdges, TermMeta, build_graph
from app.core.mdp import TabularMDP
from app.envs.registry import build
from app.plots.charts import new_chart, save_line_chart
from app.rl.agents import Algorithm, TabularConfig, train_tabular
from app.rl.evaluate import path_return, train_from_scratch, true_optimum
from app.rl.recorder import EdgeRecorder
from app.solvers import SOLVERS, NoPathError, Objective, SolverLimitError, SolverOptions
from app.solvers.registry import REPRODUCED

Row = dict[str, Any]


def grid(size: int, moves: int = 2) -> TabularMDP:
    """The Grid World of the registry (:mod:`app.envs.kinds.grid`)."""
    return build("grid", {"size": size, "moves": moves}).mdp


@dataclass(frozen=True)
class Scale:
    """How much of the paper's grid of experiments to run."""

    sizes: tuple[int, ...]
    seeds: tuple[int, ...]
    algorithms: tuple[Algorithm, ...]
    terms: tuple[int, ...]
    """Numbers of composed tasks m for RQ2/RQ3/RQ4."""
    gammas: tuple[float, ...]
    """Training discounts for the pruning experiment."""
    episodes: int = 1000


FULL = Scale(sizes=(4, 5, 6, 7, 8, 9, 10, 11, 12), seeds=tuple(range(10)),
             algorithms=("q-learning", "sarsa"), terms=(2, 3, 4, 5, 6),
             gammas=(0.0, 0.5, 0.9, 0.99))
QUICK = Scale(sizes=(4, 6), seeds=(0, 1), algorithms=("q-learning", "sarsa"), terms=(2, 3),
              gammas=(0.0, 0.99), episodes=300)


def with_linear_tasks(mdp: TabularMDP, m: int, seed: int) -> tuple[TabularMDP, list[str]]:
    """``path``, ``gold`` and m − 2 more tasks, each a seeded linear transformation
    ``a·path + b·gold`` (a, b in [0.5, 2]) — the paper's way of varying m."""
    rng = np.random.default_rng(seed)
    rewards = dict(mdp.rewards)
    tasks = ["path", "gold"]
    for j in range(m - 2):
        a, b = rng.uniform(0.5, 2.0, size=2)
        name = f"lin{j + 1}"
        rewards[name] = a * mdp.rewards["path"] + b * mdp.rewards["gold"]
        tasks.append(name)
    return replace(mdp, rewards=rewards), tasks[:m]


@dataclass
class Trained:
    """Source models trained on one env, as the store would hold them."""

    mdp: TabularMDP
    tasks: list[str]
    edges: list[ModelEdges]
    train_seconds: list[float]
    config: TabularConfig


def train_sources(mdp: TabularMDP, tasks: Sequence[str], config: TabularConfig) -> Trained:
    edges, seconds = [], []
    for i, task in enumerate(tasks):
        recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
        cfg = replace(config, seed=config.seed * 101 + i)
        t0 = time.perf_counter()
        q = train_tabular(mdp, mdp.rewards[task], cfg, recorder)
        seconds.append(time.perf_counter() - t0)
        b = recorder.all_edges(q)
        meta = TermMeta(task=task, algorithm=cfg.algorithm, gamma=cfg.gamma, alpha=cfg.alpha,
                        episodes=cfg.episodes, seed=cfg.seed)
        edges.append(b.model_edges(cfg.gamma, meta))
    return Trained(mdp, list(tasks), edges, seconds, config)


def hide_rewards(edges: ModelEdges) -> ModelEdges:
    """The same model as if uploaded as a bare Q-table: no rewards, no visit counts."""
    return replace(edges, reward=np.full(len(edges), np.nan),
                   visits=np.zeros(len(edges), dtype=np.int64))


def graph_of(trained: Trained, hidden: bool = False) -> Graph:
    terms = [hide_rewards(e) if hidden else e for e in trained.edges]
    return build_graph(terms, trained.mdp.n_actions, trained.mdp.start, trained.mdp.goals)


def run_solver(
    name: str, graph: Graph, objective: Objective, options: SolverOptions, mdp: TabularMDP,
    weights: dict[str, float], repeats: int = 3,
) -> Row:
    """One solver's path scored on the env's true rewards, with its median time."""
    solver = SOLVERS[name]
    try:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            solution = solver(graph, objective, options)
            times.append(time.perf_counter() - t0)
    except (NoPathError, SolverLimitError) as exc:
        return {"solver": name, "return": math.nan, "reached_goal": False, "solve_s": math.nan,
                "error": type(exc).__name__, "candidates": None, "pruned_pct": None}
    states, actions = solution.states.tolist(), solution.actions.tolist()
    return {
        "solver": name,
        "return": path_return(mdp, states, actions, weights, objective.gamma),
        "reached_goal": solution.reached_goal,
        "solve_s": statistics.median(times),
        "error": "",
        "candidates": solution.stats.get("candidates"),
        "pruned_pct": solution.stats.get("pruned_pct"),
    }


def quality_rows(
    mdp: TabularMDP, tasks: Sequence[str], weights: Sequence[float], config: TabularConfig,
    solvers: Iterable[str] = REPRODUCED, k: int = 1, extra: Row | None = None,
) -> list[Row]:
    """Train the sources, run every solver, train from scratch; one row per solver."""
    trained = train_sources(mdp, tasks, config)
    t0 = time.perf_counter()
    graph = graph_of(trained)
    build_s = time.perf_counter() - t0
    w = dict(zip(tasks, weights, strict=True))
    objective = Objective(tuple(weights), mdp.goals, mdp.horizon, 1.0)
    options = SolverOptions(k=k)
    scratch = train_from_scratch(mdp, w, config)
    scratch_s = scratch.train_seconds + scratch.inference_seconds
    scratch_ret = scratch.ret if scratch.rollout.reached_goal else -math.inf
    optimum = true_optimum(mdp, w).ret
    rows = []
    for name in solvers:
        r = run_solver(name, graph, objective, options, mdp, w)
        ret = r["return"] if r["reached_goal"] else -math.inf
        rows.append({
            **(extra or {}),
            "algorithm": config.algorithm, "seed": config.seed, **r,
            "scratch_return": scratch.ret, "scratch_reached_goal": scratch.rollout.reached_goal,
            "recall": int(ret >= scratch_ret and r["reached_goal"]),
            "optimum": optimum, "regret": optimum - r["return"] if r["reached_goal"] else None,
            "scratch_s": scratch_s, "speedup": scratch_s / r["solve_s"] if r["solve_s"] else None,
            "build_graph_s": build_s, "edges": graph.n_edges,
        })
    return rows


def _configs(scale: Scale) -> list[tuple[Algorithm, int]]:
    return [(a, s) for a in scale.algorithms for s in scale.seeds]


def rq1(scale: Scale, bar: tqdm) -> list[Row]:
    rows = []
    for size in scale.sizes:
        for algorithm, seed in _configs(scale):
            config = TabularConfig(algorithm=algorithm, seed=seed, episodes=scale.episodes)
            rows += quality_rows(grid(size), ["path", "gold"], [1.0, 1.0], config,
                                 extra={"W": size})
            bar.update(1)
    return rows


def rq2(scale: Scale, bar: tqdm) -> tuple[list[Row], list[Row]]:
    size = 8 if 8 in scale.sizes else scale.sizes[-1]
    weighted = []
    for alpha, beta in ((2.0, 3.0), (0.5, 1.0)):
        for algorithm, seed in _configs(scale):
            config = TabularConfig(algorithm=algorithm, seed=seed, episodes=scale.episodes)
            weighted += quality_rows(grid(size), ["path", "gold"], [alpha, beta], config,
                                     extra={"W": size, "weights": f"({alpha:g}, {beta:g})"})
            bar.update(1)
    by_m = []
    for m in scale.terms:
        for algorithm, seed in _configs(scale):
            mdp, tasks = with_linear_tasks(grid(size), m, seed)
            signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=m)
            signs[:2] = 1.0  # the paper: R1 ± R2 ± … with the first terms added
            config = TabularConfig(algorithm=algorithm, seed=seed, episodes=scale.episodes)
            by_m += quality_rows(mdp, tasks, signs.tolist(), config, extra={"W": size, "m": m})
            bar.update(1)
    return weighted, by_m


def rq3_pruning(scale: Scale, bar: tqdm) -> list[Row]:
    rows = []
    for size in scale.sizes:
        for gamma in scale.gammas:
            for seed in scale.seeds:
                config = TabularConfig(gamma=gamma, seed=seed, episodes=scale.episodes)
                rows += pruning_rows(grid(size), ["path", "gold"], config,
                                     {"W": size, "gamma": gamma, "seed": seed})
                bar.update(1)
    return rows


def pruning_rows(mdp: TabularMDP, tasks: Sequence[str], config: TabularConfig,
                 extra: Row) -> list[Row]:
    """Train the sources, then ex-nonzero-discount on their graph with stored and with
    inferred rewards (every task weighted 1): one row each, after ``extra``."""
    trained = train_sources(mdp, tasks, config)
    weights = dict.fromkeys(tasks, 1.0)
    objective = Objective(tuple(weights.values()), mdp.goals, mdp.horizon)
    rows = []
    for hidden in (False, True):
        r = run_solver("ex-nonzero-discount", graph_of(trained, hidden=hidden), objective,
                       SolverOptions(), mdp, weights, repeats=1)
        rows.append({**extra, "rewards": "inferred" if hidden else "stored", **r})
    return rows


def rq3_greedy_k(scale: Scale, bar: tqdm) -> list[Row]:
    rows = []
    size = 6
    for moves in (2, 4):
        mdp = grid(size, moves)
        for seed in scale.seeds:
            trained = train_sources(mdp, ["path", "gold"],
                                    TabularConfig(seed=seed, episodes=scale.episodes))
            graph = graph_of(trained)
            objective = Objective((1.0, 1.0), mdp.goals, mdp.horizon)
            for k in range(1, mdp.n_actions + 1):
                r = run_solver("greedy-k", graph, objective, SolverOptions(k=k), mdp,
                               {"path": 1.0, "gold": 1.0})
                rows.append({"W": size, "moves": moves, "seed": seed, "k": k, **r})
            bar.update(1)
    return rows


def rq4(scale: Scale, bar: tqdm) -> list[Row]:
    """Graph build time and memory against the number of tasks."""
    rows = []
    size = 8 if 8 in scale.sizes else scale.sizes[-1]
    for m in (1, *scale.terms):
        for seed in scale.seeds:
            mdp, tasks = with_linear_tasks(grid(size), max(m, 2), seed)
            tasks = tasks[:m]
            trained = train_sources(mdp, tasks, TabularConfig(seed=seed, episodes=scale.episodes))
            t0 = time.perf_counter()
            graph = graph_of(trained)
            build_s = time.perf_counter() - t0
            stored = sum(e.src.nbytes + e.action.nbytes + e.dst.nbytes + e.q.nbytes
                         + e.reward.nbytes + e.visits.nbytes for e in trained.edges)
            qtable = mdp.n_states * mdp.n_actions * 8
            rows.append({
                "W": size, "tasks": m, "seed": seed,
                "record_s": sum(trained.train_seconds), "build_graph_s": build_s,
                "stored_edges": sum(len(e) for e in trained.edges), "graph_edges": graph.n_edges,
                "stored_graph_mb": stored / 2**20, "q_tables_mb": m * qtable / 2**20,
                "scratch_q_table_mb": qtable / 2**20,
            })
            bar.update(1)
    return rows


# -- output -----------------------------------------------------------------------------------


def write_csv(path: Path, rows: list[Row]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def _mean_by(
    rows: list[Row], x: str, y: str, group: str, keep: Callable[[Row], bool] = lambda r: True
) -> dict[Any, tuple[list[Any], list[float]]]:
    out: dict[Any, dict[Any, list[float]]] = {}
    for r in rows:
        v = r.get(y)
        if not keep(r) or v is None or (isinstance(v, float) and not math.isfinite(v)):
            continue
        out.setdefault(r[group], {}).setdefault(r[x], []).append(float(v))
    return {g: (sorted(d), [statistics.fmean(d[k]) for k in sorted(d)]) for g, d in out.items()}


def line_plot(path: Path, rows: list[Row], x: str, y: str, group: str, title: str,
              ylabel: str, keep: Callable[[Row], bool] = lambda r: True,
              logy: bool = False, logx: bool = False) -> None:
    fig, ax = new_chart()
    for g, (xs, ys) in sorted(_mean_by(rows, x, y, group, keep).items(), key=lambda t: str(t[0])):
        ax.plot(xs, ys, marker="o", label=str(g))
    if logy:
        ax.set_yscale("log")
    if logx:
        ax.set_xscale("log")
    save_line_chart(fig, ax, path, x, ylabel, title)


def run_grid(out: Path, quick: bool = False) -> str:
    """Grid World's RQ1–RQ4 into ``out``; returns the summary's Markdown."""
    scale = QUICK if quick else FULL
    n_cfg = len(_configs(scale))
    total = (len(scale.sizes) * n_cfg + 2 * n_cfg + len(scale.terms) * n_cfg
             + len(scale.sizes) * len(scale.gammas) * len(scale.seeds) + 2 * len(scale.seeds)
             + (1 + len(scale.terms)) * len(scale.seeds))
    with tqdm(total=total, desc="reproduce", unit="run") as bar:
        quality = rq1(scale, bar)
        weighted, by_m = rq2(scale, bar)
        pruning = rq3_pruning(scale, bar)
        greedy = rq3_greedy_k(scale, bar)
        memory = rq4(scale, bar)
    files = {
        "rq1_quality_fig6_fig8.csv": quality, "rq2_weights_fig9_fig10.csv": weighted,
        "rq2_rq3_terms_fig13_fig12.csv": by_m, "rq3_pruning_fig14.csv": pruning,
        "rq3_greedy_k_fig15.csv": greedy, "rq4_build_memory_fig16_fig17.csv": memory,
    }
    for name, rows in files.items():
        write_csv(out / name, rows)
    for algorithm in scale.algorithms:
        def mine(r: Row, a: str = algorithm) -> bool:
            return bool(r["algorithm"] == a)
        line_plot(out / f"rq1_recall_{algorithm}.png", quality, "W", "recall", "solver",
                  f"RQ1 recall vs training from scratch ({algorithm})", "recall", mine)
        line_plot(out / f"rq1_reward_{algorithm}.png", quality, "W", "return", "solver",
                  f"RQ1 cumulative reward, path + gold ({algorithm})", "return", mine)
        line_plot(out / f"rq1_regret_{algorithm}.png", quality, "W", "regret", "solver",
                  f"regret against the true optimum ({algorithm})", "regret", mine)
    line_plot(out / "rq2_recall_by_m.png", by_m, "m", "recall", "solver",
              "RQ2 recall by number of terms m", "recall")
    line_plot(out / "rq3_speedup_by_W.png", quality, "W", "speedup", "solver",
              "RQ3 speed-up over training from scratch, by W", "speed-up (×)", logy=True)
    line_plot(out / "rq3_speedup_by_m.png", by_m, "m", "speedup", "solver",
              "RQ3 speed-up over training from scratch, by m", "speed-up (×)", logy=True)
    line_plot(out / "rq3_pruning.png", pruning, "W", "pruned_pct", "rewards",
              "RQ3 ex-nonzero-discount pruning %, by W", "pruned %")
    line_plot(out / "rq3_greedy_k_reward.png", greedy, "k", "return", "moves",
              "RQ3 greedy-k: return against k (6×6)", "return")
    line_plot(out / "rq3_greedy_k_time.png", greedy, "k", "solve_s", "moves",
              "RQ3 greedy-k: time against k (6×6)", "seconds")
    line_plot(out / "rq4_build_time.png", memory, "tasks", "build_graph_s", "W",
              "RQ4 time to build the graph, by number of tasks", "seconds")
    return summarize(quality, weighted, by_m, pruning, greedy, memory)


def table(rows: list[Row], key: str, columns: Sequence[Any], cell: Callable[[list[Row]], str],
          header: Callable[[Any], str] = str, by: str = "solver") -> list[str]:
    """``rows`` as a Markdown table: a line per value of ``by`` (in order of appearance), a
    column per value of ``key`` in ``columns`` (headed ``header`` of it), each cell ``cell``
    of the rows there, ``–`` where there are none."""
    lines = ["| solver | " + " | ".join(header(c) for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for s in dict.fromkeys(r[by] for r in rows):
        cells = []
        for c in columns:
            rs = [r for r in rows if r[by] == s and r[key] == c]
            cells.append(cell(rs) if rs else "–")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return lines


def recall_table(rows: list[Row], key: str, label: str | None = None,
                 note: Callable[[list[Row]], str] = lambda rs: "") -> list[str]:
    """Each solver's mean recall by ``key`` (columns headed ``label``, default ``key``), each
    cell followed by ``note`` of its rows."""
    groups = sorted({r[key] for r in rows}, key=lambda g: (isinstance(g, str), g))
    return table(rows, key, groups,
                 lambda rs: f"{100 * statistics.fmean(r['recall'] for r in rs):.0f}%" + note(rs),
                 lambda g: f"{label or key} {g}")


def _regret(rows: list[Row]) -> str:
    """The mean regret of the rows that reached a goal, and how many did not."""
    regrets = [r["regret"] for r in rows if r["regret"] is not None]
    failed = len(rows) - len(regrets)
    return ((f"{statistics.fmean(regrets):.2f}" if regrets else "–")
            + (f" ({failed} failed)" if failed else ""))


def summarize(quality: list[Row], weighted: list[Row], by_m: list[Row], pruning: list[Row],
              greedy: list[Row], memory: list[Row]) -> str:
    """The headline numbers as Markdown tables, beside the paper's."""

    def speedups(rows: list[Row]) -> str:
        vals = [r["speedup"] for r in rows if r["solver"] == "exact" and r["speedup"]]
        return f"{min(vals):,.0f}× – {max(vals):,.0f}×" if vals else "–"

    out = ["# qstore reproduce: summary", "",
           "## RQ1 recall against training from scratch (paper: 100% for its exact solvers)", ""]
    out += recall_table(quality, "W")
    out += ["", "## RQ1 mean regret against the env's true optimum (the paper has none)", ""]
    out += table(quality, "W", sorted({r["W"] for r in quality}), _regret, lambda w: f"W {w}")
    out += ["", "## RQ2 recall with weights (paper: ExNonZeroDiscount 100%)", ""]
    out += recall_table(weighted, "weights")
    out += ["", "## RQ2 recall by number of terms m", ""]
    out += recall_table(by_m, "m")
    out += ["", "## RQ3", "",
            f"- exact speed-up over training from scratch, by W: {speedups(quality)} "
            "(paper: 6–50× on Grid)",
            f"- by m: {speedups(by_m)}; weighted: {speedups(weighted)} (paper: 5–25×)"]
    for mode in ("stored", "inferred"):
        vals = [r["pruned_pct"] for r in pruning if r["rewards"] == mode and r["pruned_pct"]
                is not None]
        if vals:
            out.append(f"- ex-nonzero-discount pruning with {mode} rewards: mean "
                       f"{statistics.fmean(vals):.1f}% (paper: ≈ 8%)")
    for moves in (2, 4):
        for k in sorted({r["k"] for r in greedy if r["moves"] == moves}):
            rs = [r for r in greedy if r["moves"] == moves and r["k"] == k and r["reached_goal"]]
            if rs:
                out.append(f"- greedy-k, {moves} moves, k = {k}: mean return "
                           f"{statistics.fmean(r['return'] for r in rs):.1f}, mean time "
                           f"{1000 * statistics.fmean(r['solve_s'] for r in rs):.2f} ms")
    out += ["", f"## RQ4 graph against Q-tables ({memory[0]['W']}×{memory[0]['W']})", "",
            "| tasks | stored graph MB | l Q-tables MB | build graph ms |", "|---|---|---|---|"]
    for m in sorted({r["tasks"] for r in memory}):
        rs = [r for r in memory if r["tasks"] == m]
        out.append(f"| {m} | {statistics.fmean(r['stored_graph_mb'] for r in rs):.4f} | "
                   f"{statistics.fmean(r['q_tables_mb'] for r in rs):.4f} | "
                   f"{1000 * statistics.fmean(r['build_graph_s'] for r in rs):.2f} |")
    return "\n".join(out) + "\n"
