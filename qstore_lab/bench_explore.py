"""``qstore bench explore``: environment steps until the recorded model's front is right, for
``cover``, ``random`` and morl-baselines' Pareto Q-Learning, in one run.

Every explorer steps the env inside qstore's recording wrapper (:class:`RecordEdges`, a model
on a live server), so what is measured is what a record holds. After each step that adds a
new ``(s, a)`` (a deterministic env's front changes only then) the exact Pareto front over the
recorded edges is computed in-process (:func:`app.solvers.fronts.pareto.pareto_front`, γ = 1)
and scored against MO-Gymnasium's published ``pareto_front(1.0)``: its hypervolume as a share
of the published one's (pymoo, morl-baselines' reference points), and whether the two fronts
are the same set (``steps_to_front``: the first step they are). On FrozenLake 8×8 on ice (one
objective, stochastic) the score is the true-``P`` value of the optimal policy of ``P̂`` (the
counts so far; :mod:`app.rl.expected`) as a share of the true optimum, at checkpoints ×1.25
apart; ``steps_to_front`` is the first at ≥ 0.99. On resource-gathering (stochastic, its
enemies' odds unknown to qstore, so no true ``P`` to score on) the score is the share of the
pairs seen that are at cover's visit target: steps to full coverage.

Runs stop at the exact front (or coverage) or at their budget. Several seeds each; the table
has the median steps with the min–max, and the plot (``docs/explore.png``) the median score
against steps with the interquartile band. PQL (the extra ``pql``) is skipped with a note
without it, and on FrozenLake (one objective: PQL needs a vector reward) and
resource-gathering.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.contract.models import ModelCreate
from app.core.graph import ModelEdges, build_graph
from app.sdk.client import Client
from app.sdk.cover import CoverConfig, explore
from app.sdk.recording import RecordConfig, RecordEdges, gym_env_of, run_policy
from app.sdk.server_process import running_server
from app.solvers import NoPathError, Objective
from app.solvers.fronts.pareto import pareto_front
from qstore_lab.bench_pql import _hv, _same

EXPLORERS = ("cover", "random", "pql")
REACHED = 0.99
"""FrozenLake's bar: a policy worth this share of the true optimum."""


@dataclass(frozen=True)
class Bench:
    """One env of the bench."""

    label: str
    kind: str
    params: dict[str, Any]
    budget: int
    """Env steps an explorer gets at most."""
    ref_point: tuple[float, ...] | None = None
    """The hypervolume's reference point (deterministic envs); ``None``: a stochastic env."""
    seeds: int = 5
    sweep: tuple[int, ...] = ()
    """Other visit targets for cover (one seed each): the measurement of its default."""


ENVS = (
    Bench("dst-convex", "mo-gymnasium", {"id": "deep-sea-treasure-v0"}, 60_000, (0.0, -25.0)),
    Bench("dst-concave", "mo-gymnasium", {"id": "deep-sea-treasure-concave-v0"}, 60_000,
          (0.0, -25.0)),
    *(Bench(f"fruit-tree-{d}", "mo-gymnasium", {"id": "fruit-tree-v0", "kwargs": {"depth": d}},
            30_000, (0.0,) * 6) for d in (5, 6, 7)),
    Bench("resource-gathering", "mo-gymnasium", {"id": "resource-gathering-v0"}, 200_000,
          seeds=2),
    Bench("frozenlake-8x8-ice", "gymnasium",
          {"id": "FrozenLake-v1", "kwargs": {"map_name": "8x8"}}, 650_000, seeds=3,
          sweep=(30, 100)),
)
QUICK = ("dst-concave", "fruit-tree-5")
QUICK_BUDGET = 3_000
PQL_SEEDS = 3
"""Pareto Q-Learning's seeds (its steps cost ~1–2 ms each here)."""


class Reached(Exception):
    """The score hit its bar: the run stops here."""


@dataclass
class Curve:
    """One run's score against env steps."""

    steps: list[int] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    reached_at: int | None = None


class Scored(RecordEdges):
    """The recording wrapper, scoring what it holds as it grows: after each new ``(s, a)``
    (``per_pair``), else at steps ×1.25 apart."""

    def attach(self, score: Callable[[Scored], tuple[float, bool]], per_pair: bool) -> Curve:
        self.score = score
        """``(score, at its bar)`` of the edges recorded so far."""
        self.per_pair = per_pair
        self.scored_pairs, self.next_check = 0, 1_000
        self.curve = Curve()
        return self.curve

    def _due(self) -> bool:
        if self.per_pair:
            pairs, self.scored_pairs = self.scored_pairs, len(self._successor)
            return pairs != self.scored_pairs
        if self.steps < self.next_check:
            return False
        self.next_check = int(self.next_check * 1.25)
        return True

    def record(self, s: int, a: int, s2: int, reward: Any) -> None:
        super().record(s, a, s2, reward)
        if self._due():
            value, reached = self.score(self)
            self.curve.steps.append(self.steps)
            self.curve.scores.append(value)
            if reached and self.curve.reached_at is None:
                self.curve.reached_at = self.steps
            if reached and self.per_pair:
                raise Reached  # a deterministic record's front, once exact, stays exact


def _columns(env: RecordEdges) -> tuple[Any, Any, Any, Any, Any]:
    keys = list(env.edges)
    src, action, dst = (np.array([k[i] for k in keys], dtype=np.int64) for i in range(3))
    rewards = np.array([np.atleast_1d(env.edges[k][0]) for k in keys], dtype=np.float64)
    visits = np.array([env.edges[k][1] for k in keys], dtype=np.int64)
    return src, action, dst, rewards, visits


def _front_score(published: Any, ref: Any, registered: dict[str, Any]
                 ) -> Callable[[Scored], tuple[float, bool]]:
    """Hypervolume share and sameness of the exact Pareto front over the recorded edges."""
    goals = np.asarray(registered["goals"], dtype=np.int64)
    objective = Objective((1.0,) * published.shape[1], goals, int(registered["horizon"]))
    full = _hv(published, ref)

    def score(env: Scored) -> tuple[float, bool]:
        src, action, dst, rewards, visits = _columns(env)
        zeros = np.zeros(len(src))
        terms = [ModelEdges(src, action, dst, zeros, rewards[:, i], visits, 0.0)
                 for i in range(rewards.shape[1])]
        graph = build_graph(terms, env.n_actions, int(registered["start"]), goals)
        try:
            front = pareto_front(graph, objective, max_points=10**6, max_work=10**12)
        except NoPathError:
            return 0.0, False
        found = np.array([p.returns for p in front.points], dtype=np.float64)
        return _hv(found, ref) / full, _same(found, published)

    return score


def _value_score(registered: dict[str, Any]) -> Callable[[Scored], tuple[float, bool]]:
    """The true-``P`` value of ``P̂``'s optimal policy, as a share of the true optimum."""
    from app.core.mdp import StochasticMDP
    from app.envs.registry import build
    from app.rl.expected import optimal, policy_value

    true = build(registered["kind"], registered["params"]).outcomes
    reward = true.composed_reward({n: 1.0 for n in registered["reward_names"]})
    best = optimal(true, reward).value

    def score(env: Scored) -> tuple[float, bool]:
        src, action, dst, rewards, visits = _columns(env)
        p_hat = StochasticMDP.from_outcomes(
            name="p-hat", kind="empirical", n_states=true.n_states,
            action_names=true.action_names, src=src, action=action, dst=dst,
            prob=visits.astype(np.float64),
            rewards={n: rewards[:, i] for i, n in enumerate(registered["reward_names"])},
            start=true.start, goals=true.goals, horizon=true.horizon)
        plan = optimal(p_hat, p_hat.composed_reward(
            {n: 1.0 for n in registered["reward_names"]}), open_value=-math.inf)
        share = policy_value(true, reward, plan.actions) / best
        return share, share >= REACHED

    return score


def _coverage_score(target: int) -> Callable[[Scored], tuple[float, bool]]:
    """The share of the ``(s, a)`` seen that are at the visit target."""
    def score(env: Scored) -> tuple[float, bool]:
        n_sa: dict[tuple[int, int], int] = {}
        for (s, a, _), (_, visits) in env.edges.items():
            n_sa[s, a] = n_sa.get((s, a), 0) + visits
        at = sum(v >= target for v in n_sa.values())
        return at / len(n_sa), False  # coverage is known whole only when cover stops

    return score


def _register(client: Client, bench: Bench) -> dict[str, Any]:
    body = {"name": bench.label, "kind": bench.kind, "params": bench.params}
    r = client.http.post("/envs", json=body)
    if r.status_code == 422 and "register" in r.json():  # stochastic: registered by shape
        r = client.http.post("/envs", json={**body, **r.json()["register"]})
    if r.status_code != 201:
        raise RuntimeError(f"{bench.label}: {r.text}")
    registered: dict[str, Any] = r.json()
    return registered


def run_one(client: Client, bench: Bench, registered: dict[str, Any], explorer: str, seed: int,
            budget: int, cover: CoverConfig | None = None) -> dict[str, Any]:
    """One explorer, one seed: its curve and the steps it needed (``None``: not in budget)."""
    model = client.create_model(bench.label, ModelCreate(
        task=f"{explorer}-{seed}", algorithm="cover" if explorer == "cover" else "external",
        gamma=1.0, seed=seed, components=registered["reward_names"]))
    env = Scored(gym_env_of(registered), client, int(model["id"]), batch_edges=10**9)
    stochastic = registered["dynamics"] == "stochastic"
    cover = cover or CoverConfig()
    target = cover.target(stochastic)
    if bench.ref_point is not None:
        front = env.unwrapped.pareto_front(gamma=1.0)  # type: ignore[attr-defined]
        published = np.asarray(front, dtype=np.float64)
        curve = env.attach(_front_score(published, np.asarray(bench.ref_point), registered),
                           per_pair=True)
    elif registered["kind"] == "gymnasium":
        curve = env.attach(_value_score(registered), per_pair=False)
    else:
        curve = env.attach(_coverage_score(target), per_pair=False)
    horizon = int(registered["horizon"])
    t0 = time.perf_counter()
    stopped = "budget"
    try:
        if explorer == "cover":
            run = explore(env, cover, seed=seed, horizon=horizon, max_steps=budget)
            stopped = run.stopped
        elif explorer == "random":
            run_policy(env, RecordConfig(policy="random", seed=seed, episodes=10**9,
                                         max_steps=budget), horizon=horizon, progress=False)
        else:
            _pql(env, bench, seed, budget)
    except Reached:
        stopped = "reached"
    seconds = time.perf_counter() - t0
    if stopped == "complete" and curve.reached_at is None and bench.ref_point is None \
            and registered["kind"] != "gymnasium":
        curve.reached_at = env.steps  # cover's own word: every pair at its target
    if env.steps and (not curve.steps or curve.steps[-1] != env.steps):
        value, _ = env.score(env)
        curve.steps.append(env.steps)
        curve.scores.append(value)
    env.env.close()
    env.close()
    return {"env": bench.label, "explorer": explorer, "seed": seed, "min_visits": target,
            "steps": env.steps,
            "steps_to_front": curve.reached_at, "final_score": curve.scores[-1] if curve.scores
            else 0.0, "stopped": stopped, "seconds": seconds, "edges": len(env.edges),
            "curve": [curve.steps, curve.scores]}


def _pql(env: Scored, bench: Bench, seed: int, budget: int) -> None:
    """Pareto Q-Learning with its own DST settings (as ``bench front --pql``), in chunks."""
    from morl_baselines.multi_policy.pareto_q_learning.pql import PQL

    ref = np.asarray(bench.ref_point, dtype=np.float64)
    agent = PQL(env, ref, gamma=1.0, initial_epsilon=1.0, epsilon_decay_steps=50_000,
                final_epsilon=0.2, seed=seed, log=False)
    agent.train(total_timesteps=budget, eval_env=None, ref_point=ref, log_every=budget + 1)


def skipped_pql() -> str | None:
    from qstore_lab.bench_pql import missing_pql

    return missing_pql()


def bench_explore(quick: bool = False, out_png: Path | None = None
                  ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every env × explorer × seed: the summary rows and the runs (with their curves)."""
    no_pql = skipped_pql()
    if no_pql is not None:
        print(f"{no_pql}: Pareto Q-Learning is skipped", flush=True)
    benches = [b for b in ENVS if not quick or b.label in QUICK]
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp, \
            running_server(f"sqlite:///{Path(tmp) / 'explore.db'}") as base, \
            Client(base) as client:
        for bench in benches:
            registered = _register(client, bench)
            for explorer in EXPLORERS:
                if explorer == "pql" and (no_pql is not None or bench.ref_point is None):
                    continue
                budget = min(bench.budget, QUICK_BUDGET) if quick else bench.budget
                seeds = 1 if quick else min(bench.seeds, PQL_SEEDS if explorer == "pql"
                                            else bench.seeds)
                for seed in range(seeds):
                    runs.append(run_one(client, bench, registered, explorer, seed, budget))
                    _show(runs[-1])
            for m in () if quick else bench.sweep:
                runs.append(run_one(client, bench, registered, "cover", 0, bench.budget,
                                    CoverConfig(min_visits=m)))
                runs[-1]["explorer"] = f"cover m={m}"
                _show(runs[-1])
    rows = summarize(runs)
    if out_png is not None:
        plot(runs, out_png)
    return rows, runs


def _show(run: dict[str, Any]) -> None:
    print(f"{run['env']} {run['explorer']} seed {run['seed']}: {run['steps']} steps "
          f"({run['stopped']}), to the front {run['steps_to_front']}, score "
          f"{run['final_score']:.4f}, {run['seconds']:.1f} s", flush=True)


def _spread(values: list[int | None]) -> dict[str, Any]:
    got = [v for v in values if v is not None]
    return {"median": statistics.median(got) if len(got) == len(values) else None,
            "min": min(got) if got else None, "max": max(got) if got else None,
            "reached": f"{len(got)}/{len(values)}"}


def summarize(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per env × explorer: median steps to the front (``None`` unless every seed got
    there), min–max, and cover's advantage (the other's median over cover's)."""
    rows = []
    for label in dict.fromkeys(r["env"] for r in runs):
        mine = [r for r in runs if r["env"] == label]
        cover = _spread([r["steps_to_front"] for r in mine if r["explorer"] == "cover"])
        for explorer in dict.fromkeys(r["explorer"] for r in mine):
            theirs = [r for r in mine if r["explorer"] == explorer]
            spread = _spread([r["steps_to_front"] for r in theirs])
            ratio = None
            if cover["median"]:
                # a seed that never got there counts at its budget: a lower bound on the ratio
                other = statistics.median(r["steps_to_front"] or r["steps"] for r in theirs)
                ratio = other / cover["median"]
            rows.append({"env": label, "explorer": explorer, "seeds": len(theirs),
                         "steps_to_front": spread["median"], "min": spread["min"],
                         "max": spread["max"], "reached": spread["reached"],
                         "vs_cover": ratio,
                         "final_score": statistics.median(r["final_score"] for r in theirs)})
    return rows


def _median_curve(curves: list[list[list[float]]], grid: Any) -> tuple[Any, Any, Any]:
    """Each run's score as a step function on ``grid`` (its last score past its end)."""
    table = np.array([[c[1][max(int(np.searchsorted(c[0], x, side="right")) - 1, 0)]
                       if c[0] and x >= c[0][0] else 0.0 for x in grid] for c in curves])
    return (np.median(table, axis=0), np.percentile(table, 25, axis=0),
            np.percentile(table, 75, axis=0))


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    """A panel per env: each explorer's median score against steps, its IQR shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(r["env"] for r in runs))
    cols = 4
    fig, axes = plt.subplots(math.ceil(len(labels) / cols), cols, dpi=110,
                             figsize=(3.4 * cols, 2.8 * math.ceil(len(labels) / cols)),
                             squeeze=False)
    labels_of: dict[str, int] = {}
    for ax, label in zip(axes.flat, labels, strict=False):
        mine = [r for r in runs if r["env"] == label]
        top = max(r["steps"] for r in mine)
        grid = np.unique(np.geomspace(10, max(top, 11), 200).astype(int))
        for explorer in dict.fromkeys(r["explorer"] for r in mine):
            curves = [r["curve"] for r in mine if r["explorer"] == explorer]
            mid, lo, hi = _median_curve(curves, grid)
            color = f"C{labels_of.setdefault(explorer, len(labels_of))}"  # one per explorer
            ax.plot(grid, mid, label=explorer, color=color)
            ax.fill_between(grid, lo, hi, color=color, alpha=0.2)
        ax.set_xscale("log")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(labels):]:
        ax.axis("off")
    fig.supxlabel("env steps")
    fig.supylabel("score: HV share (FrozenLake: value share; RG: pairs at target)",
                  fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
