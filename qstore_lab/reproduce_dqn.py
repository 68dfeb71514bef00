"""``qstore reproduce``, deep RL (paper Figs. 7 and 11): DQN models composed, on Grid World and
Query Refinement. Needs the extra ``deep``; :func:`available` says whether it is installed.

Per app, size and seed: a DQN (:mod:`app.rl.dqn`, its default hyperparameters) is trained on
each source task (grid ``path``, ``gold``; query ``closeness``, ``coverage``) and exported as a
model, with every available ``(s, a)`` as an edge (``edges = available``: q from the network,
the env's reward, the replay buffer's visits) and, separately, with only the pairs its replay
buffer holds (``edges = visited``, as a tabular model's edges are). For each weight vector a
DQN is trained from scratch on the composed reward — the paper's ground truth for DQN — and its
greedy rollout scored. Solvers on the stored graph:

- ``dqn-greedy`` (the paper's DQN Greedy: each network's greedy policy, spliced at shared
  states, best spliced path): it reads the networks' q, no guarantee;
- ``exact`` over the stored rewards: optimal over the stored graph whatever the networks
  learned. With every available edge stored that graph is the env's, so exact is the env's
  true optimum; with visited edges only, the optimum over what the sources' replay buffers saw.

Recall as in the paper: 1 when the solver's path reaches a goal with a composed return ≥ the
scratch DQN's (any return, if the scratch DQN reaches none). Two more measures, because the
scratch DQN can be a weak yardstick: ``recall_return`` compares the returns alone, goal reached
or not (on query-7 the scratch DQN never reaches a goal: with one-hot states it cannot see the
horizon, and its bootstrapped value of wandering among high-coverage queries, +2–3 a step at
γ = 0.99, dwarfs the goal's +10 — also with 30 000 steps), and ``optimal`` says whether the
solver found the env's true optimum. Every training's learning curve is kept: episode returns
and the greedy policy's return over training.
"""

from __future__ import annotations

import importlib
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from app.core.graph import Graph, ModelEdges, TermMeta, build_graph
from app.core.mdp import FloatArray, TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import path_return, true_optimum
from app.solvers import Objective, SolverOptions
from qstore_lab.reproduce import Row, line_plot, run_solver, table, write_csv

if TYPE_CHECKING:
    from app.rl.dqn import DQNResult, EdgeSet

SOLVERS = ("dqn-greedy", "exact")
EDGE_SETS: tuple[EdgeSet, ...] = ("available", "visited")
WEIGHTS_FULL = ((1.0, 1.0), (2.0, 3.0), (0.5, 1.0))


def available() -> bool:
    """Whether the extra ``deep`` (stable-baselines3, gymnasium, torch) can be imported."""
    try:
        for name in ("gymnasium", "stable_baselines3"):
            importlib.import_module(name)
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class DQNScale:
    grid_sizes: tuple[int, ...]
    query_features: tuple[int, ...]
    seeds: tuple[int, ...]
    weights: tuple[tuple[float, float], ...]
    timesteps: int
    """Environment steps of every training (sources and scratch)."""


DQN_FULL = DQNScale(grid_sizes=(4, 5, 6, 7, 8), query_features=(7,), seeds=(0, 1, 2),
                    weights=WEIGHTS_FULL, timesteps=10_000)
DQN_QUICK = DQNScale(grid_sizes=(4,), query_features=(7,), seeds=(0,), weights=((1.0, 1.0),),
                     timesteps=3_000)


@dataclass(frozen=True)
class App:
    app: str
    mdp: TabularMDP
    tasks: tuple[str, str]
    size: int
    """W on the grid, |X| on query."""


def apps(scale: DQNScale) -> list[App]:
    from qstore_lab.reproduce_query import query_env

    out = [App("grid", make_grid(w), ("path", "gold"), w) for w in scale.grid_sizes]
    out += [App("query", query_env(n), ("closeness", "coverage"), n)
            for n in scale.query_features]
    return out


def model_edges(result: DQNResult, edges: EdgeSet) -> ModelEdges:
    """A trained DQN as the store would hold it (``algorithm: "dqn"``)."""
    from app.rl.dqn import dqn_edges

    b = dqn_edges(result, edges)
    cfg = result.config
    meta = TermMeta(task=result.task, algorithm="dqn", gamma=cfg.gamma,
                    alpha=cfg.learning_rate, seed=cfg.seed)
    return b.model_edges(cfg.gamma, meta)


def _training_row(a: App, seed: int, model: str, result: DQNResult, reward: FloatArray,
                  optimum: float) -> Row:
    from app.rl.dqn import random_policy_return, rollout_return

    rollout = result.rollout()
    curve = result.curve
    visits, invalid = result.visits()
    return {
        "app": a.app, "env": a.mdp.name, "states": a.mdp.n_states, "seed": seed,
        "model": model, "timesteps": result.config.total_timesteps,
        "episodes": len(curve.episode_returns), "train_s": result.train_seconds,
        "random_return": random_policy_return(a.mdp, reward),
        "greedy_return_before": curve.eval_returns[0] if curve.eval_returns else None,
        "greedy_return_after": rollout_return(a.mdp, rollout, reward),
        "reached_goal_after": rollout.reached_goal, "optimum": optimum,
        "buffer_transitions": int(visits.sum()) + invalid, "noop_transitions": invalid,
        "edges_visited": int((visits > 0).sum()),
        "edges_available": int((a.mdp.next_state >= 0).sum()),
    }


def _curve_rows(a: App, seed: int, model: str, result: DQNResult) -> list[Row]:
    return [{"app": a.app, "env": a.mdp.name, "seed": seed, "model": model, **r}
            for r in result.curve.rows()]


def _normalized_plot(path: Path, trainings: Sequence[tuple[str, DQNResult, float, float]],
                     title: str) -> None:
    """Every training's greedy return over time, scaled so that 0 is the random policy's
    expected return and 1 the optimum."""
    from app.plots.charts import new_chart, save_line_chart

    fig, ax = new_chart(7.2, 4.6)
    for label, result, random_ret, optimum in trainings:
        span = optimum - random_ret
        if not result.curve.eval_returns or abs(span) < 1e-12:
            continue
        ys = [(r - random_ret) / span for r in result.curve.eval_returns]
        ax.plot(result.curve.eval_steps, ys, marker=".", ms=3, lw=1, label=label)
    ax.axhline(1.0, ls="--", lw=1, color="k")
    ax.axhline(0.0, ls=":", lw=1, color="k")
    save_line_chart(fig, ax, path, "timestep", "greedy return (0: random policy, 1: optimum)",
                    title, legend_size=6, legend_columns=2)


def dqn_experiments(scale: DQNScale, out: Path,
                    bar: tqdm[Any]) -> tuple[list[Row], list[Row], list[Row]]:
    """Recall rows, one row per training, and the learning curves' rows."""
    from app.rl.dqn import DQNConfig, random_policy_return, train_dqn, write_curve

    recall: list[Row] = []
    trainings: list[Row] = []
    curves: list[Row] = []
    plotted: list[tuple[str, DQNResult, float, float]] = []
    curve_dir = out / "dqn_curves"
    base = DQNConfig(total_timesteps=scale.timesteps)
    for a in apps(scale):
        mdp = a.mdp
        for seed in scale.seeds:
            sources = []
            for i, task in enumerate(a.tasks):
                result = train_dqn(mdp, task, replace(base, seed=seed * 101 + i))
                optimum = true_optimum(mdp, {task: 1.0}).ret
                trainings.append(_training_row(a, seed, task, result, mdp.rewards[task],
                                               optimum))
                curves += _curve_rows(a, seed, task, result)
                if seed == scale.seeds[0]:
                    _keep_curve(plotted, write_curve, curve_dir, a, task, result,
                                random_policy_return(mdp, mdp.rewards[task]), optimum)
                sources.append(result)
                bar.update(1)
            graphs: dict[str, Graph] = {}
            build_s: dict[str, float] = {}
            for edges in EDGE_SETS:
                t0 = time.perf_counter()
                graphs[edges] = build_graph([model_edges(r, edges) for r in sources],
                                            mdp.n_actions, mdp.start, mdp.goals)
                build_s[edges] = time.perf_counter() - t0
            for weights in scale.weights:
                w = dict(zip(a.tasks, weights, strict=True))
                label = f"({weights[0]:g}, {weights[1]:g})"
                composed = mdp.composed_reward(w)
                scratch = train_dqn(mdp, composed, replace(base, seed=seed))
                rollout = scratch.rollout()
                scratch_ret = path_return(mdp, rollout.states, rollout.actions, w)
                optimum = true_optimum(mdp, w).ret
                model = f"scratch {label}"
                trainings.append(_training_row(a, seed, model, scratch, composed, optimum))
                curves += _curve_rows(a, seed, model, scratch)
                if seed == scale.seeds[0]:
                    _keep_curve(plotted, write_curve, curve_dir, a, model, scratch,
                                random_policy_return(mdp, composed), optimum)
                bar.update(1)
                target = scratch_ret if rollout.reached_goal else -math.inf
                objective = Objective(tuple(weights), mdp.goals, mdp.horizon, 1.0)
                for kept, graph in graphs.items():
                    for name in SOLVERS:
                        r = run_solver(name, graph, objective, SolverOptions(), mdp, w)
                        ret = r["return"] if r["reached_goal"] else -math.inf
                        raw = r["return"] if math.isfinite(r["return"]) else -math.inf
                        recall.append({
                            "app": a.app, "env": mdp.name, "size": a.size,
                            "states": mdp.n_states, "seed": seed, "weights": label,
                            "edges": kept, "label": f"{name} ({kept} edges)", **r,
                            "scratch_return": scratch_ret,
                            "scratch_reached_goal": rollout.reached_goal,
                            "recall": int(r["reached_goal"] and ret >= target),
                            "recall_return": int(raw >= scratch_ret - 1e-9),
                            "optimal": int(r["reached_goal"]
                                           and abs(r["return"] - optimum) <= 1e-9),
                            "optimum": optimum,
                            "regret": optimum - r["return"] if r["reached_goal"] else None,
                            "scratch_s": scratch.train_seconds,
                            "speedup": scratch.train_seconds / r["solve_s"]
                            if r["solve_s"] and math.isfinite(r["solve_s"]) else None,
                            "build_graph_s": build_s[kept], "graph_edges": graph.n_edges,
                            "timesteps": scale.timesteps,
                        })
    if plotted:
        _normalized_plot(out / "dqn_learning_curves.png", plotted,
                         f"DQN learning ({scale.timesteps} steps, seed {scale.seeds[0]})")
    return recall, trainings, curves


def _keep_curve(plotted: list[tuple[str, DQNResult, float, float]], write: Any, curve_dir: Path,
                a: App, model: str, result: DQNResult, random_ret: float,
                optimum: float) -> None:
    name = f"{a.mdp.name}_{model}".replace(" ", "_").replace("(", "").replace(")", "") \
        .replace(",", "")
    write(result.curve, curve_dir, name, title=f"DQN on {a.mdp.name}: {model}",
          references={"optimum (goal reached)": optimum, "random policy": random_ret})
    plotted.append((f"{a.mdp.name} {model}", result, random_ret, optimum))


def run_dqn(out: Path, quick: bool) -> str:
    """Run the DQN experiments into ``out``; returns the summary's Markdown."""
    from app.rl.dqn import DQNConfig, config_dict

    scale = DQN_QUICK if quick else DQN_FULL
    n_apps = len(scale.grid_sizes) + len(scale.query_features)
    total = n_apps * len(scale.seeds) * (2 + len(scale.weights))
    with tqdm(total=total, desc="reproduce dqn", unit="training") as bar:
        recall, trainings, curves = dqn_experiments(scale, out, bar)
    write_csv(out / "dqn_recall_fig7_fig11.csv", recall)
    write_csv(out / "dqn_training.csv", trainings)
    write_csv(out / "dqn_learning_curves.csv", curves)
    first = f"({scale.weights[0][0]:g}, {scale.weights[0][1]:g})"
    for app in ("grid", "query"):
        def fig7(r: Row, a: str = app) -> bool:
            return bool(r["app"] == a and r["weights"] == first)

        def mine(r: Row, a: str = app) -> bool:
            return bool(r["app"] == a)

        line_plot(out / f"dqn_recall_fig7_{app}.png", recall, "size", "recall", "label",
                  f"DQN recall vs a DQN trained from scratch, {app}, weights {first} "
                  f"(x: {'W' if app == 'grid' else '|X|'})", "recall", fig7)
        line_plot(out / f"dqn_recall_fig11_{app}.png", recall, "weights", "recall", "label",
                  f"DQN recall by reward weights, {app}", "recall", mine)
    config = config_dict(replace(DQNConfig(), total_timesteps=scale.timesteps))
    return summarize_dqn(recall, trainings, config)


def summarize_dqn(recall: list[Row], trainings: list[Row], config: dict[str, Any]) -> str:
    envs = list(dict.fromkeys(r["env"] for r in recall))
    shown = ", ".join(f"{k} {v}" for k, v in config.items()
                      if k not in ("seed", "eval_every", "torch_threads"))
    out = ["", "# Deep RL: DQN models (paper Figs. 7, 11)", "",
           f"DQN (stable-baselines3), one-hot states, defaults of `app.rl.dqn.DQNConfig`: "
           f"{shown}. The paper's code trained 1000 steps with learning_starts = 50000: its "
           "networks never updated.", "",
           "## Learning: the greedy policy's return before and after training (mean over "
           "seeds)", "",
           "| env | model | random policy | greedy before | greedy after | optimum | goal "
           "reached | train s |", "|---|---|---|---|---|---|---|---|"]
    for env in dict.fromkeys(r["env"] for r in trainings):
        for model in dict.fromkeys(r["model"] for r in trainings if r["env"] == env):
            rs = [r for r in trainings if r["env"] == env and r["model"] == model]

            def mean(key: str, rs: list[Row] = rs) -> str:
                vals = [float(r[key]) for r in rs if r[key] is not None]
                return f"{statistics.fmean(vals):.2f}" if vals else "–"

            reached = sum(bool(r["reached_goal_after"]) for r in rs)
            out.append(f"| {env} | {model} | {mean('random_return')} | "
                       f"{mean('greedy_return_before')} | {mean('greedy_return_after')} | "
                       f"{mean('optimum')} | {reached}/{len(rs)} | {mean('train_s')} |")
    out += ["", "An optimum here is the best return of a path that reaches a goal; a policy "
            "that never reaches one (query coverage wanders among high-coverage queries) "
            "can score above it.", ""]
    for weights in dict.fromkeys(r["weights"] for r in recall):
        rows = [r for r in recall if r["weights"] == weights]
        out += [f"## Recall against a DQN trained from scratch, weights {weights} "
                "(paper: DQN Greedy below 100%)", ""]
        out += table(rows, "env", envs,
                     lambda rs: f"{100 * statistics.fmean(r['recall'] for r in rs):.0f}%",
                     by="label")
        out.append("")
    out += ["## Recall on returns alone (goal or not) · how often the env's optimum is found "
            "(all weights)", ""]
    out += table(recall, "env", envs,
                 lambda rs: f"{100 * statistics.fmean(r['recall_return'] for r in rs):.0f}% · "
                            f"{100 * statistics.fmean(r['optimal'] for r in rs):.0f}% optimal",
                 by="label")
    no_goal = sorted({r["env"] for r in recall if not r["scratch_reached_goal"]})
    if no_goal:
        scratch_runs = [r for r in trainings if r["model"].startswith("scratch")]
        n = sum(1 for r in scratch_runs if not r["reached_goal_after"])
        out.append("")
        out.append(f"The DQN trained from scratch reached no goal in {n} of {len(scratch_runs)} "
                   f"runs (on "
                   f"{', '.join(no_goal)}): there the paper's recall counts every solver that "
                   "reaches a goal as a hit, and the returns alone tell more.")
    out.append("")
    regrets = {}
    for label in dict.fromkeys(r["label"] for r in recall):
        vals = [r["regret"] for r in recall if r["label"] == label and r["regret"] is not None]
        failed = sum(1 for r in recall if r["label"] == label and r["regret"] is None)
        regrets[label] = (f"{statistics.fmean(vals):.3f}" if vals else "–") \
            + (f" ({failed} reached no goal)" if failed else "")
    scratch = [r for r in trainings if r["model"].startswith("scratch")]
    scratch_regret = [r["optimum"] - r["greedy_return_after"] for r in scratch
                      if r["reached_goal_after"]]
    out += ["## Regret against the env's true optimum (mean over all runs)", ""]
    out += [f"- {label}: {value}" for label, value in regrets.items()]
    if scratch_regret:
        out.append(f"- DQN from scratch: {statistics.fmean(scratch_regret):.3f}"
                   f" ({len(scratch) - len(scratch_regret)} reached no goal)")
    speed = [r["speedup"] for r in recall if r["speedup"] and r["solver"] == "exact"]
    if speed:
        out.append(f"- exact's speed-up over training a DQN from scratch: "
                   f"{min(speed):,.0f}× – {max(speed):,.0f}×")
    return "\n".join(out) + "\n"


__all__ = ["DQN_FULL", "DQN_QUICK", "DQNScale", "available", "run_dqn", "summarize_dqn"]
