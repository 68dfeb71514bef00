"""Random stochastic models as m terms' recorded counts, and a plain reference for them.

A problem is an env ``(s, a) -> {s': p}`` over a few states (cycles and self-loops allowed),
and m terms, each a model that recorded, for some ``(s, a)``, counts n_i(s, a, s') over some
of the successors (a term may miss a successor another saw) with its own reward per outcome.
State ids are arbitrary labels. :func:`reference` solves it with none of qstore's code: the
estimated model (the ``(s, a)`` every term recorded, P̂ pooled over the models on the union of
their successors, each term's reward its own mean R̂_i(s, a) over the outcomes it saw) and
finite-horizon value iteration written out with dicts; :func:`evaluate`, :func:`source_policy`
and :func:`gpi_policy` are the same plain dynamic programming for a given policy (one
:func:`backup` and one :func:`policy_step` for all of them).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.core.graph import ModelEdges

SA = tuple[int, int]


@dataclass(frozen=True)
class Problem:
    n_actions: int
    states: tuple[int, ...]
    counts: tuple[dict[SA, dict[int, int]], ...]
    """Per term: ``(s, a) -> {s': n_i(s, a, s')}``."""
    rewards: tuple[dict[tuple[int, int, int], float], ...]
    """Per term: ``(s, a, s') -> r_i``."""
    start: int
    goals: tuple[int, ...]
    q: tuple[dict[SA, float], ...] = ()
    """Per term: its stored ``Q_i(s, a)`` (none: NaN)."""

    def model_edges(self, shuffle: np.random.Generator | None = None) -> list[ModelEdges]:
        out = []
        for i, (counts, rewards) in enumerate(zip(self.counts, self.rewards, strict=True)):
            q = self.q[i] if self.q else {}
            rows = sorted((s, a, d, n, rewards[s, a, d], q.get((s, a), math.nan))
                          for (s, a), succ in counts.items() for d, n in succ.items())
            if shuffle is not None:
                rows = [rows[i] for i in shuffle.permutation(len(rows))]
            col = list(zip(*rows, strict=True)) if rows else [()] * 6
            out.append(ModelEdges(
                src=np.array(col[0], dtype=np.int64), action=np.array(col[1], dtype=np.int64),
                dst=np.array(col[2], dtype=np.int64), q=np.array(col[5], dtype=np.float64),
                reward=np.array(col[4], dtype=np.float64),
                visits=np.array(col[3], dtype=np.int64), gamma=0.9, stochastic=True))
        return out


def random_problem(rng: np.random.Generator, *, n_states: int = 7, n_actions: int = 3,
                   terms: int = 2, dag: bool = False) -> Problem:
    labels = tuple(int(x) for x in rng.choice(1000, size=n_states, replace=False))
    n_goals = min(int(rng.integers(1, 3)), n_states - 1)
    goals = tuple(int(g) for g in rng.choice(labels[1:], size=n_goals, replace=False))
    env: dict[SA, list[int]] = {}
    for i, s in enumerate(labels):
        if s in goals:
            continue
        for a in range(n_actions):
            if rng.random() < 0.2:
                continue
            pool = labels[i + 1:] if dag else labels
            if not pool:
                continue
            k = int(rng.integers(1, min(3, len(pool)) + 1))
            env[s, a] = sorted(int(x) for x in rng.choice(pool, size=k, replace=False))
    counts: list[dict[SA, dict[int, int]]] = []
    rewards: list[dict[tuple[int, int, int], float]] = []
    for _ in range(terms):
        c: dict[SA, dict[int, int]] = {}
        r: dict[tuple[int, int, int], float] = {}
        for (s, a), succ in env.items():
            if rng.random() < 0.1:
                continue  # this term never took (s, a)
            seen = [d for d in succ if rng.random() < 0.95] or succ[:1]
            c[s, a] = {d: int(rng.integers(1, 20)) for d in seen}
            for d in seen:
                r[s, a, d] = float(rng.uniform(-1.0, 1.0))
        counts.append(c)
        rewards.append(r)
    q = tuple({key: float(rng.uniform(-1.0, 1.0)) for key in c} for c in counts)
    return Problem(n_actions, labels, tuple(counts), tuple(rewards), labels[0], goals, q)


@dataclass(frozen=True)
class Reference:
    p: dict[SA, dict[int, float]]
    """P̂ of every kept ``(s, a)``."""
    visits: dict[SA, int]
    value: float
    """V_H(start)."""
    policy: dict[tuple[int, int], int]
    """``(s, k) -> a`` wherever some action is finite."""
    term_values: list[float]
    goal_probability: float
    reached: set[tuple[int, int]]
    """``(s, k)`` the policy reaches from ``(start, H)`` (s not a goal, k ≥ 1)."""


def kept_model(problem: Problem, pooled: list[bool] | None = None
               ) -> tuple[dict[SA, dict[int, float]], dict[SA, int]]:
    """P̂ and n(s, a) of the ``(s, a)`` every term recorded, over the union of successors."""
    pooled = pooled or [True] * len(problem.counts)
    keys = set(problem.counts[0])
    for c in problem.counts[1:]:
        keys &= set(c)
    p, n = {}, {}
    for key in keys:
        total: dict[int, int] = {}
        for c, use in zip(problem.counts, pooled, strict=True):
            if use:
                for d, k in c[key].items():
                    total[d] = total.get(d, 0) + k
        n[key] = sum(total.values())
        p[key] = {d: k / n[key] for d, k in total.items()}
    return p, n


def mean_rewards(problem: Problem) -> tuple[dict[tuple[int, int, int], float], ...]:
    """Per term, ``(s, a, s') -> R̂_i(s, a) = Σ n_i r_i / n_i`` on every successor of every
    kept ``(s, a)`` (so ``Σ_s' P̂ · R̂_i = R̂_i``)."""
    p, _ = kept_model(problem)
    out = []
    for c, r in zip(problem.counts, problem.rewards, strict=True):
        mine = {}
        for (s, a), succ in p.items():
            mean = sum(k * r[s, a, d] for d, k in c[s, a].items()) / sum(c[s, a].values())
            mine.update({(s, a, d): mean for d in succ})
        out.append(mine)
    return tuple(out)


RewardC = Callable[[int, int, int], float]
"""``r_c(s, a, s')``."""
Values = dict[int, float]
"""``V(s)`` at some steps left."""


def composed_reward(rewards: tuple[dict[tuple[int, int, int], float], ...],
                    weights: list[float]) -> RewardC:
    """``r_c(s, a, s') = Σ_i w_i r_i(s, a, s')`` of the terms' ``rewards``."""

    def r_c(s: int, a: int, d: int) -> float:
        return sum(w * r[s, a, d] for w, r in zip(weights, rewards, strict=True))

    return r_c


def backup(p: dict[SA, dict[int, float]], r_c: RewardC, gamma: float, v: Values, s: int,
           a: int) -> float:
    """``Q(s, a) = Σ_s' P̂ (r_c + γ V(s'))`` on the next step's ``v``; ``−∞`` if some
    successor's value is."""
    if any(v[d] == -math.inf for d in p[s, a]):
        return -math.inf
    return sum(pr * (r_c(s, a, d) + gamma * v[d]) for d, pr in p[s, a].items())


def policy_step(problem: Problem, policy: dict[tuple[int, int], int], k: int,
                p: dict[SA, dict[int, float]], r_c: RewardC, gamma: float, v: Values) -> Values:
    """``V_k`` of ``policy`` (``(s, k) -> a``, missing: no action) from ``V_{k−1}`` = ``v``:
    0 at a goal, ``−∞`` where it has no action."""
    goals = set(problem.goals)
    out = {}
    for s in problem.states:
        a = policy.get((s, k))
        if s in goals:
            out[s] = 0.0
        elif a is None:
            out[s] = -math.inf
        else:
            out[s] = backup(p, r_c, gamma, v, s, a)
    return out


def reference(problem: Problem, weights: list[float], gamma: float, horizon: int,
              pooled: list[bool] | None = None) -> Reference:
    p, visits = kept_model(problem, pooled)
    goals = set(problem.goals)
    states = list(problem.states)
    rewards = mean_rewards(problem)
    r_c = composed_reward(rewards, weights)
    v = {s: 0.0 for s in states}
    policy: dict[tuple[int, int], int] = {}
    for k in range(1, horizon + 1):
        nv = {}
        for s in states:
            if s in goals:
                nv[s] = 0.0
                continue
            best, best_a = -math.inf, None
            for a in range(problem.n_actions):
                if (s, a) in p:
                    q = backup(p, r_c, gamma, v, s, a)
                    if q > best:
                        best, best_a = q, a
            nv[s] = best
            if best_a is not None:
                policy[s, k] = best_a
        v = nv
    if v[problem.start] == -math.inf:
        return Reference(p, visits, -math.inf, policy, [], 0.0, set())
    # the policy followed forward: per-term values, goal probability, reached (s, k)
    dist = {problem.start: 1.0}
    term_values = [0.0] * len(weights)
    goal_p = 0.0
    reached = set()
    for t in range(horizon):
        k = horizon - t
        nd: dict[int, float] = {}
        for s, pr in dist.items():
            if s in goals:
                goal_p += pr
                continue
            a = policy[s, k]
            reached.add((s, k))
            for d, pd in p[s, a].items():
                for i, r in enumerate(rewards):
                    term_values[i] += gamma ** t * pr * pd * r[s, a, d]
                nd[d] = nd.get(d, 0.0) + pr * pd
        dist = nd
    goal_p += sum(pr for s, pr in dist.items() if s in goals)
    return Reference(p, visits, v[problem.start], policy, term_values, goal_p, reached)


def evaluate(problem: Problem, policy: dict[tuple[int, int], int], weights: list[float],
             gamma: float, horizon: int, p: dict[SA, dict[int, float]]) -> float:
    """V_H(start) of ``policy`` (``(s, k) -> a``, missing: no action), ``−∞`` if unknown."""
    r_c = composed_reward(mean_rewards(problem), weights)
    v = {s: 0.0 for s in problem.states}
    for k in range(1, horizon + 1):
        v = policy_step(problem, policy, k, p, r_c, gamma, v)
    return v[problem.start]


def source_policy(problem: Problem, p: dict[SA, dict[int, float]], i: int, horizon: int
                  ) -> dict[tuple[int, int], int]:
    """Term i's greedy policy in its own q over the kept (s, a), every steps left."""
    out = {}
    for s in problem.states:
        acts = [a for a in range(problem.n_actions) if (s, a) in p]
        if acts:
            best = max(acts, key=lambda a: (problem.q[i][s, a], -a))
            out.update({(s, k): best for k in range(1, horizon + 1)})
    return out


def gpi_policy(problem: Problem, p: dict[SA, dict[int, float]],
               sources: list[dict[tuple[int, int], int]], weights: list[float], gamma: float,
               horizon: int) -> dict[tuple[int, int], int]:
    """argmax_a max_i Q_k^{π_i}(s, a), with each source's values by plain evaluation."""
    goals = set(problem.goals)
    r_c = composed_reward(mean_rewards(problem), weights)
    values = [{s: 0.0 for s in problem.states} for _ in sources]
    out = {}
    for k in range(1, horizon + 1):
        for s in problem.states:
            if s in goals:
                continue
            best, best_a = -math.inf, None
            for a in range(problem.n_actions):
                if (s, a) not in p:
                    continue
                for v in values:
                    q = backup(p, r_c, gamma, v, s, a)
                    if q > best:
                        best, best_a = q, a
            if best_a is not None:
                out[s, k] = best_a
        values = [policy_step(problem, src, k, p, r_c, gamma, v)
                  for src, v in zip(sources, values, strict=True)]
    return out
