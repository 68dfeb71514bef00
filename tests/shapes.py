"""Stored graphs at the edges of what the compiled kernels index, posted over HTTP, and the
plain-Python answers they must give.

A :class:`Shape` is a deterministic env's edges with one reward per objective on each; its
builders are the shapes the kernels' tables are sized from (one state, no edges, every state
a goal, a star of many actions and goals, a tree, a long chain, a chain with cycles), and any
shape's ids can be moved up to just below 2⁶³−1. The oracles are written out with lists and
dicts, none of qstore's code: the best composed return by finite-horizon dynamic programming,
every start-to-goal path by depth-first search (where there are few), and the non-dominated
subset of a set of return vectors.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import httpx
import numpy as np

from tests.helpers import ndjson, post_edges, unique_name

TOP = 2**63 - 1
"""The largest int64."""


def top_base(n_states: int, n_actions: int) -> int:
    """The largest base at which an env of ``n_states`` ids and ``n_actions`` can be
    registered (its ``n_states × n_actions`` must fit an int64): ids just below 2⁶³−1 with one
    action, below 2⁶²−1 with two."""
    return TOP // n_actions - n_states


@dataclass(frozen=True)
class Shape:
    name: str
    n_states: int
    n_actions: int
    start: int
    goals: tuple[int, ...]
    horizon: int
    edges: tuple[tuple[int, int, int], ...]
    """``(src, action, dst)`` in local ids ``0..n_states-1``."""
    rewards: tuple[tuple[float, ...], ...]
    """One row an edge: its reward on every objective."""
    base: int = 0
    """Every state id as posted is its local id plus this."""

    @property
    def m(self) -> int:
        return len(self.rewards[0]) if self.rewards else 1

    def at(self, base: int) -> Shape:
        return replace(self, base=base)

    @cached_property
    def by_key(self) -> dict[tuple[int, int], tuple[int, tuple[float, ...]]]:
        """``(src, action) -> (dst, rewards)``, in local ids."""
        return {(s, a): (d, r) for (s, a, d), r in zip(self.edges, self.rewards, strict=True)}

    def out(self) -> dict[int, list[tuple[int, int, tuple[float, ...]]]]:
        """``src -> [(action, dst, rewards)]``, in local ids."""
        adj: dict[int, list[tuple[int, int, tuple[float, ...]]]] = {}
        for (s, a, d), r in zip(self.edges, self.rewards, strict=True):
            adj.setdefault(s, []).append((a, d, r))
        return adj


# -- the shapes ---------------------------------------------------------------------------------


def _shape(name: str, n: int, n_actions: int, goals, horizon: int, edges, rewards,
           start: int = 0) -> Shape:
    return Shape(name, n, n_actions, start, tuple(sorted(int(g) for g in goals)), horizon,
                 tuple((int(s), int(a), int(d)) for s, a, d in edges),
                 tuple(tuple(float(x) for x in r) for r in rewards))


def one_state(rng: np.random.Generator, m: int) -> Shape:
    """One state, the start and a goal, with a self-loop."""
    return _shape("one-state", 1, 1, [0], 3, [(0, 0, 0)], [rng.integers(-5, 6, m)])


def no_edges(rng: np.random.Generator, m: int) -> Shape:
    return _shape("no-edges", 3, 2, [2], 4, [], [])


def every_state_a_goal(rng: np.random.Generator, m: int) -> Shape:
    n = 40
    edges = [(s, a, int(rng.integers(s + 1, n))) for s in range(n - 1) for a in range(2)]
    return _shape("every-state-a-goal", n, 2, range(n), 5, edges,
                  rng.integers(-5, 6, (len(edges), m)))


def star(rng: np.random.Generator, m: int, leaves: int = 10_000) -> Shape:
    """``leaves`` actions from the start, each to a goal of its own; on two objectives every
    leaf is Pareto-optimal (its returns ``(x, leaves − x)`` for a distinct x)."""
    x = rng.permutation(leaves)
    rewards = (np.stack([x, leaves - x], axis=1) if m == 2
               else rng.integers(0, 100, (leaves, m)))
    edges = [(0, a, a + 1) for a in range(leaves)]
    return _shape("star", leaves + 1, leaves, range(1, leaves + 1), 2, edges, rewards)


def tree(rng: np.random.Generator, m: int, branching: int = 8, depth: int = 4) -> Shape:
    """A full tree, children numbered after their parent, its leaves the goals."""
    inner = sum(branching**i for i in range(depth))
    n = inner + branching**depth
    edges = [(s, a, s * branching + a + 1) for s in range(inner) for a in range(branching)]
    return _shape(f"tree-{branching}x{depth}", n, branching, range(inner, n), depth, edges,
                  rng.integers(0, 10, (len(edges), m)))


def chain(rng: np.random.Generator, m: int, length: int = 10_000) -> Shape:
    """``length`` steps from the start to the one goal, horizon exactly ``length``."""
    edges = [(s, 0, s + 1) for s in range(length)]
    return _shape("chain", length + 1, 1, [length], length, edges,
                  rng.integers(-3, 4, (length, m)))


def cyclic_chain(rng: np.random.Generator, m: int, length: int = 40) -> Shape:
    """A chain with a step back and a self-loop at every state: cycles everywhere, so the
    kernels' (state, steps left) passes run; the horizon leaves room for detours."""
    edges, rewards = [], []
    for s in range(length):
        for a, d in ((0, s + 1), (1, max(s - 1, 0)), (2, s)):
            edges.append((s, a, d))
            rewards.append(rng.integers(-3, 4, m) if a == 0 else rng.integers(-1, 2, m))
    return _shape("cyclic-chain", length + 1, 3, [length], length + 20, edges, rewards)


def random_dag(rng: np.random.Generator, m: int, n: int = 12, n_actions: int = 3) -> Shape:
    """A small DAG with several goals and dead ends (few enough paths to enumerate)."""
    edges = [(s, a, int(rng.integers(s + 1, n))) for s in range(n - 1) for a in range(n_actions)
             if rng.random() < 0.7]
    goals = {n - 1, *(int(g) for g in rng.integers(1, n, 2))}
    return _shape("random-dag", n, n_actions, goals, n, edges,
                  rng.integers(-5, 6, (len(edges), m)))


# -- posting one ----------------------------------------------------------------------------


def post_shape(http: httpx.Client, shape: Shape, vector: bool
               ) -> tuple[str, list[dict[str, Any]]]:
    """Register the env and its models (sealed); the env's name and the terms, one an
    objective. ``vector``:
    one model of ``m`` components (its edges carry no q), else ``m`` models of one reward
    each, with q (the reward: any q will do for the solvers that read it)."""
    env = unique_name(shape.name)
    b = shape.base
    r = http.post("/envs", json={
        "name": env, "n_states": b + shape.n_states, "n_actions": shape.n_actions,
        "start": b + shape.start, "goals": [b + g for g in shape.goals],
        "horizon": shape.horizon})
    assert r.status_code == 201, r.text

    def model(components: list[str] | None, lines: Iterator[dict[str, Any]]) -> int:
        body: dict[str, Any] = {"task": "t", "algorithm": "external", "gamma": 1.0}
        if components:
            body["components"] = components
        created = http.post(f"/envs/{env}/models", json=body)
        assert created.status_code == 201, created.text
        model_id = int(created.json()["id"])
        posted = post_edges(http, model_id, ndjson(lines))
        assert posted.status_code == 200, posted.text
        assert http.post(f"/models/{model_id}/seal").status_code == 200
        return model_id

    steps = list(zip(shape.edges, shape.rewards, strict=True))
    if vector:
        names = [f"c{i}" for i in range(shape.m)]
        model_id = model(names, ({"src": b + s, "action": a, "dst": b + d, "reward": list(r)}
                                 for (s, a, d), r in steps))
        return env, [{"model": model_id, "component": c} for c in names]
    return env, [{"model": model(None, ({"src": b + s, "action": a, "dst": b + d, "reward": r[i],
                                    "q": r[i]} for (s, a, d), r in steps))}
            for i in range(shape.m)]


# -- oracles ------------------------------------------------------------------------------------


def best_return(shape: Shape, weights, gamma: float = 1.0) -> float:
    """The best composed return of a path of at most ``horizon`` steps from the start that
    ends on entering a goal (``−inf``: none): backward induction over (state, steps left),
    one pass when every edge goes to a higher id and no path is longer than the horizon."""
    goal = set(shape.goals)
    adj = shape.out()
    composed = {s: [(d, sum(w * x for w, x in zip(weights, r, strict=True)))
                    for _a, d, r in succ] for s, succ in adj.items()}
    dag = all(d > s for s, _a, d in shape.edges)
    if dag:
        value = [-math.inf] * shape.n_states
        longest = [0] * shape.n_states
        for s in range(shape.n_states - 1, -1, -1):
            if s in goal:
                value[s] = 0.0
                continue
            for d, r in composed.get(s, []):
                value[s] = max(value[s], r + gamma * value[d])
                longest[s] = max(longest[s], longest[d] + 1)
        if longest[shape.start] <= shape.horizon:
            return value[shape.start]
    value = [0.0 if s in goal else -math.inf for s in range(shape.n_states)]
    for _ in range(shape.horizon):
        value = [0.0 if s in goal else max(
            (r + gamma * value[d] for d, r in composed.get(s, [])), default=-math.inf)
            for s in range(shape.n_states)]
    return value[shape.start]


def path_returns(shape: Shape, gamma: float = 1.0, limit: int = 20_000
                 ) -> list[tuple[float, ...]] | None:
    """Every start-to-goal path's vector of returns (at most ``horizon`` steps, ending on
    entering a goal); ``None`` past ``limit`` paths or dead ends explored."""
    goal = set(shape.goals)
    adj = shape.out()
    found: list[tuple[float, ...]] = []
    todo = [(shape.start, 0, (0.0,) * shape.m)]
    visited = 0
    while todo:
        s, t, ret = todo.pop()
        visited += 1
        if visited > 4 * limit or len(found) > limit:
            return None
        if s in goal:
            found.append(ret)
            continue
        if t < shape.horizon:
            todo.extend((d, t + 1, tuple(x + gamma**t * y for x, y in zip(ret, r, strict=True)))
                        for _a, d, r in adj.get(s, []))
    return found


def non_dominated(vectors: list[tuple[float, ...]]) -> set[tuple[float, ...]]:
    """The distinct vectors no other weakly dominates (exact: the shapes' returns are
    integers); numpy, a block of rows at a time, since the shapes have up to 10⁴."""
    if not vectors:  # no path reaches a goal
        return set()
    v = np.unique(np.asarray(vectors, dtype=float).reshape(len(vectors), -1), axis=0)
    keep = np.ones(len(v), dtype=bool)
    for lo in range(0, len(v), 512):
        block = v[lo:lo + 512]
        ge = np.ones((len(block), len(v)), dtype=bool)  # ge[i, j]: v[j] ≥ block[i]
        for k in range(v.shape[1]):
            ge &= v[None, :, k] >= block[:, None, k]
        ge[np.arange(len(block)), np.arange(lo, lo + len(block))] = False
        keep[lo:lo + 512] = ~ge.any(axis=1)
    return {tuple(x) for x in v[keep].tolist()}
