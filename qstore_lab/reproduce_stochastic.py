"""``qstore reproduce --parts stochastic``: composing on stochastic envs, measured on their true
``P`` (issue 12's measures; the paper leaves stochastic MDPs open, §7.4).

For each env, seed and number N of episodes, the sources are Q-learning models (the paper's
hyperparameters), one per task, each trained for N episodes in the env while it records every
outcome it takes — ``(s, a, s')`` with its count n(s, a, s'), the reward and its latest q: what
``RecordEdges`` stores. Then, on the graph of their edges (the estimated model P̂):

- ``exact``, ``gpi`` and ``transfer`` compose ``Σ wᵢ rᵢ`` into a policy;
- ``scratch`` is Q-learning on ``Σ wᵢ rᵢ`` in the env itself, with as many env steps as the
  sources took together (its greedy policy);

and every policy is evaluated on the env's **true** ``P`` by backward induction
(:mod:`app.rl.expected`; where a composed policy names no action — a state the sources never
left — it acts uniformly at random): ``regret`` = the true optimum − that value. ``speedup`` is
scratch's (training + inference) time over the compose's (graph build + solve), in one run.

Envs: FrozenLake 4×4 and 8×8 on ice (one reward, ``reward``: the probability of reaching the
goal within the horizon, at γ = 1) and the 6×6 grid with slip 0.1 composing ``path + gold``
from two sources. A compose runs over the ``(s, a)`` both sources recorded (the build's rule:
P̂ pooled on the union of their successors, each source's reward its own mean per ``(s, a)``),
and refuses (``NoPathError``, a failed row) when every policy may slip into a state outside
them.
"""

from __future__ import annotations

import importlib.util
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from app.core.graph import ModelEdges, TermMeta
from app.core.graph_stochastic import build_stochastic_graph
from app.core.graph_stochastic import warm_up as warm_up_graph
from app.core.mdp import IntArray, StochasticMDP
from app.envs.registry import build
from app.rl.agents import TabularConfig, train_tabular
from app.rl.expected import optimal, policy_table, policy_value
from app.rl.recorder import outcome_edges
from app.solvers import NoPathError, Objective, SolverLimitError, SolverOptions
from app.solvers.registry import REGISTRY, warm_up
from qstore_lab.reproduce import Row, line_plot, write_csv

HAS_GYM = importlib.util.find_spec("gymnasium") is not None
COMPOSERS = ("exact", "gpi", "transfer")
"""The solvers compared with training from scratch."""


@dataclass(frozen=True)
class StochasticEnv:
    label: str
    kind: str
    params: dict[str, object]
    weights: dict[str, float]


ENVS = (
    StochasticEnv("frozenlake-4x4", "gymnasium", {"id": "FrozenLake-v1"}, {"reward": 1.0}),
    StochasticEnv("frozenlake-8x8", "gymnasium",
                  {"id": "FrozenLake-v1", "kwargs": {"map_name": "8x8"}}, {"reward": 1.0}),
    StochasticEnv("grid-6-slip0.1", "grid", {"size": 6, "slip": 0.1},
                  {"path": 1.0, "gold": 1.0}),
)


@dataclass(frozen=True)
class StochasticScale:
    envs: tuple[str, ...]
    episodes: tuple[int, ...]
    seeds: tuple[int, ...]


STOCHASTIC_FULL = StochasticScale(envs=tuple(e.label for e in ENVS),
                                  episodes=(10, 30, 100, 300, 1000, 3000), seeds=tuple(range(5)))
STOCHASTIC_QUICK = StochasticScale(envs=("frozenlake-4x4", "grid-6-slip0.1"), episodes=(10, 300),
                                   seeds=(0,))
SOURCE_CONFIG = TabularConfig(epsilon_decay=0.999)
"""The paper's hyperparameters (α 0.1, γ 0.99, ε from 1 to 0.01) but ε decaying ×0.999 an
episode, not ×0.99: on ice the paper's schedule stops exploring before the sources have seen
the goal of the 8×8 lake (their models then hold no reward at all)."""


def recorded_edges(mdp: StochasticMDP, counts: IntArray, q: np.ndarray, task: str,
                   config: TabularConfig, model_id: int) -> ModelEdges:
    """The outcomes a source took (``counts`` > 0) as a stochastic model's stored edges:
    ``(s, a, s')`` sorted, n(s, a, s'), the outcome's reward, the source's q of ``(s, a)``."""
    edges = outcome_edges(mdp, mdp.rewards[task], counts, q, np.flatnonzero(counts > 0))
    meta = TermMeta(model_id=model_id, task=task, algorithm=config.algorithm,
                    gamma=config.gamma, alpha=config.alpha, episodes=config.episodes,
                    seed=config.seed)
    return edges.model_edges(config.gamma, meta, stochastic=True)


def run_env(env: StochasticEnv, episodes: int, seed: int) -> list[Row]:
    """One env, N episodes a source, one seed: a row per solver and one for scratch."""
    mdp = build(env.kind, env.params).outcomes
    tasks = list(env.weights)
    reward = mdp.composed_reward(env.weights)
    best = optimal(mdp, reward).value
    edges, steps = [], 0
    for i, task in enumerate(tasks):
        config = replace(SOURCE_CONFIG, episodes=episodes, seed=seed * 101 + i)
        counts = np.zeros(mdp.n_outcomes, dtype=np.int64)
        q = train_tabular(mdp, mdp.rewards[task], config, outcome_counts=counts)
        edges.append(recorded_edges(mdp, counts, q, task, config, model_id=i + 1))
        steps += int(counts.sum())
    objective = Objective(tuple(env.weights[t] for t in tasks), mdp.goals, mdp.horizon, 1.0)
    base: Row = {"env": env.label, "seed": seed, "episodes": episodes, "env_steps": steps,
                 "optimum": best, "edges": sum(len(e) for e in edges)}
    t0 = time.perf_counter()
    scratch_config = replace(SOURCE_CONFIG, episodes=10**9, seed=seed * 101 + len(tasks))
    q = train_tabular(mdp, reward, scratch_config, max_steps=steps)
    greedy = np.where(mdp.valid, q, -np.inf).argmax(axis=1)  # inference: its greedy policy
    scratch_s = time.perf_counter() - t0
    scratch_value = policy_value(mdp, reward, greedy)
    rows = [{**base, "solver": "scratch", "value": scratch_value, "regret": best - scratch_value,
             "seconds": scratch_s, "speedup": 1.0, "min_visits": None, "error": ""}]
    for name in COMPOSERS:
        t0 = time.perf_counter()
        try:
            graph = build_stochastic_graph(edges, mdp.n_actions, mdp.start)
            solution = REGISTRY[name].run(graph, objective, SolverOptions())
        except (NoPathError, SolverLimitError) as exc:
            rows.append({**base, "solver": name, "value": math.nan, "regret": math.nan,
                         "seconds": math.nan, "speedup": None, "min_visits": None,
                         "error": type(exc).__name__})
            continue
        seconds = time.perf_counter() - t0
        policy = solution.policy
        assert policy is not None  # a stochastic graph's solvers answer with a policy
        table = policy_table(
            ({"state": s, "steps_left": k, "action": a} for s, k, a in zip(
                policy.states.tolist(), policy.steps_left.tolist(), policy.actions.tolist(),
                strict=True)), mdp.n_states, mdp.horizon)
        value = policy_value(mdp, reward, table)
        rows.append({**base, "solver": name, "value": value, "regret": best - value,
                     "seconds": seconds, "speedup": scratch_s / seconds if seconds else None,
                     "min_visits": policy.min_visits, "error": "",
                     "estimated_value": policy.expected_return})
    return rows


def run_stochastic(out: Path, quick: bool = False) -> str:
    """Every env × episodes × seed into ``out``; returns the summary's Markdown."""
    scale = STOCHASTIC_QUICK if quick else STOCHASTIC_FULL
    envs = [e for e in ENVS if e.label in scale.envs]
    skipped = [e.label for e in envs if e.kind == "gymnasium" and not HAS_GYM]
    if skipped:
        print(f"stochastic: {', '.join(skipped)} skipped: gymnasium is not installed "
              "(pip install -e \".[gym]\")")
        envs = [e for e in envs if e.label not in skipped]
    warm_up()  # compiled (or loaded from numba's cache) before any compose is timed
    warm_up_graph()
    rows: list[Row] = []
    total = len(envs) * len(scale.episodes) * len(scale.seeds)
    with tqdm(total=total, desc="stochastic", unit="run") as bar:
        for env in envs:
            for episodes in scale.episodes:
                for seed in scale.seeds:
                    rows += run_env(env, episodes, seed)
                    bar.update(1)
    write_csv(out / "stochastic_regret.csv", rows)
    for env in envs:
        def mine(r: Row, label: str = env.label) -> bool:
            return bool(r["env"] == label)

        def composed(r: Row, label: str = env.label) -> bool:
            return bool(r["env"] == label and r["solver"] != "scratch")

        line_plot(out / f"stochastic_regret_{env.label}.png", rows, "episodes", "regret",
                  "solver", f"regret on the true P against episodes recorded ({env.label})",
                  "regret (true optimum − value)", mine, logx=True)
        line_plot(out / f"stochastic_speedup_{env.label}.png", rows, "episodes", "speedup",
                  "solver", f"speed-up over Q-learning from scratch ({env.label})",
                  "speed-up (×)", composed, logy=True, logx=True)
    note = "".join(f"\n{label} skipped: gymnasium is not installed.\n" for label in skipped)
    return summarize(rows, envs) + note


def summarize(rows: Sequence[Row], envs: Sequence[StochasticEnv]) -> str:
    out = ["", "# Stochastic envs (issue 12): regret on the true P against episodes recorded",
           "", "Mean regret over seeds; `scratch` had the sources' env steps (the `steps` row); "
           "speed-up: scratch's training + inference over exact's graph build + solve.", ""]
    for env in envs:
        mine = [r for r in rows if r["env"] == env.label]
        counts = sorted({r["episodes"] for r in mine})
        out += [f"## {env.label} (true optimum {mine[0]['optimum']:.4f})", "",
                "| solver | " + " | ".join(f"N {n}" for n in counts) + " |",
                "|---|" + "---|" * len(counts)]
        steps = [statistics.fmean(r["env_steps"] for r in mine
                                  if r["episodes"] == n and r["solver"] == "scratch")
                 for n in counts]
        out.append("| steps | " + " | ".join(f"{s:,.0f}" for s in steps) + " |")
        for solver in ("scratch", *COMPOSERS):
            cells = []
            for n in counts:
                vals = [r["regret"] for r in mine if r["solver"] == solver
                        and r["episodes"] == n and math.isfinite(r["regret"])]
                failed = sum(1 for r in mine if r["solver"] == solver and r["episodes"] == n
                             and not math.isfinite(r["regret"]))
                cells.append((f"{statistics.fmean(vals):.4f}" if vals else "–")
                             + (f" ({failed} failed)" if failed else ""))
            out.append(f"| {solver} | " + " | ".join(cells) + " |")
        ups = []
        for n in counts:
            vals = [r["speedup"] for r in mine
                    if r["solver"] == "exact" and r["episodes"] == n and r["speedup"]]
            ups.append(f"{statistics.median(vals):,.0f}×" if vals else "–")
        out += ["| exact's speed-up (median) | " + " | ".join(ups) + " |", ""]
    return "\n".join(out) + "\n"
