"""Random small stored graphs for property tests of app/core/graph.py and the solvers.

A problem is a deterministic base model ``(src, action) -> dst`` over at most 7 states and 3
actions (self-loops and cycles allowed, or a DAG), and 1–3 terms, each recording a subset of
the base edges (in a shuffled order) with its own rewards. Every term shares the base ``dst``,
so the edges every term has are the intersection of their key sets. State ids are arbitrary
distinct labels, to exercise the graph's renumbering.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from hypothesis import strategies as st

from app.core.graph import Graph, ModelEdges, TermMeta, build_graph
from app.solvers import NoPathError, Objective, Solution, SolverOptions

Key = tuple[int, int]
Step = tuple[int, int, int]
"""``(src, action, dst)``, in env labels."""


@dataclass(frozen=True)
class Problem:
    n_actions: int
    states: tuple[int, ...]
    base: dict[Key, int]
    """``(src, action) -> dst`` in env labels."""
    term_edges: tuple[dict[Key, float], ...]
    """Per term: the edges it recorded and their reward."""
    orders: tuple[tuple[int, ...], ...]
    """Per term: the order its edges are stored in (a permutation)."""
    start: int
    goals: tuple[int, ...]
    horizon: int
    gamma: float
    weights: tuple[float, ...]
    dag: bool

    @property
    def common(self) -> dict[Key, tuple[int, tuple[float, ...]]]:
        """The edges every term recorded: ``(src, action) -> (dst, per-term rewards)``."""
        keys = set(self.term_edges[0])
        for t in self.term_edges[1:]:
            keys &= set(t)
        return {k: (self.base[k], tuple(t[k] for t in self.term_edges)) for k in sorted(keys)}

    def model_edges(self, gamma: float = 0.9) -> list[ModelEdges]:
        return [model_edges(self.base, t, order, gamma) for t, order in
                zip(self.term_edges, self.orders, strict=True)]

    def goal_array(self) -> np.ndarray:
        return np.array(sorted(self.goals), dtype=np.int64)


def model_edges(
    base: dict[Key, int], rewards: dict[Key, float], order=None, gamma: float = 0.9,
    q: dict[Key, float] | None = None,
) -> ModelEdges:
    keys = sorted(rewards)
    if order is not None:
        keys = [keys[i] for i in order]
    n = len(keys)
    return ModelEdges(
        src=np.array([k[0] for k in keys], dtype=np.int64).reshape(n),
        action=np.array([k[1] for k in keys], dtype=np.int64).reshape(n),
        dst=np.array([base[k] for k in keys], dtype=np.int64).reshape(n),
        q=np.array([(q or {}).get(k, 0.0) for k in keys], dtype=np.float64).reshape(n),
        reward=np.array([rewards[k] for k in keys], dtype=np.float64).reshape(n),
        visits=np.ones(n, dtype=np.int64),
        gamma=gamma,
    )


GAMMAS = st.one_of(st.sampled_from([0.0, 0.5, 0.9, 1.0]), st.floats(0.0, 1.0))
WEIGHTS = st.one_of(
    st.sampled_from([1.0, -1.0, 2.0, 0.0]), st.floats(-5, 5, allow_nan=False)
)
REWARD_KINDS = ("int", "float", "dyadic")


def _reward(rng: np.random.Generator, kind: str) -> float:
    if kind == "int":
        return float(rng.integers(-10, 11))
    if kind == "dyadic":
        return float(rng.integers(-20, 21)) / 2
    return float(rng.uniform(-10, 10))


def make_problem(
    rng: np.random.Generator,
    *,
    dag: bool,
    rewards: str,
    gamma: float,
    weights: Sequence[float],
    max_states: int = 7,
    max_horizon: int = 8,
    all_terms_full: bool = False,
) -> Problem:
    """A random problem with ``len(weights)`` terms (1–3), its structure drawn from ``rng``."""
    n = int(rng.integers(1, max_states + 1) if rng.random() < 0.3
            else rng.integers(min(4, max_states), max_states + 1))
    n_actions = int(rng.choice([1, 2, 2, 3, 3]))
    density = float(rng.choice([0.4, 0.7, 0.9, 1.0]))
    horizon = int(rng.integers(0, max_horizon + 1) if rng.random() < 0.3
                  else rng.integers(min(2, max_horizon), max_horizon + 1))

    labels = [int(x) for x in rng.choice(41, size=n, replace=False)]
    rank = rng.permutation(n).tolist()  # on a DAG, edges go up in rank
    base: dict[Key, int] = {}
    for i in range(n):
        for a in range(n_actions):
            targets = [j for j in range(n) if rank[j] > rank[i]] if dag else list(range(n))
            if targets and rng.random() < density:
                base[(labels[i], a)] = labels[int(rng.choice(targets))]
    term_edges = []
    orders = []
    for _ in weights:
        full = all_terms_full or rng.random() < 0.6
        keys = [k for k in sorted(base) if full or rng.random() < 0.85]
        term_edges.append({k: _reward(rng, rewards) for k in keys})
        orders.append(tuple(rng.permutation(len(keys)).tolist()))
    # mostly the first state in rank (on a DAG: a source), else any
    start = labels[rank.index(0)] if rng.random() < 0.7 else labels[int(rng.integers(n))]
    # mostly 1–3 goals the start can reach over the base edges, else any states but the start;
    # sometimes (10%) the start is a goal too, sometimes (5%) there are no goals
    near = sorted(_reachable_base(base, start) - {start})
    others = near if near and rng.random() < 0.8 else [x for x in labels if x != start]
    others = others or labels
    goals = {others[int(i)] for i in rng.integers(len(others), size=int(rng.integers(1, 4)))}
    pick = rng.random()
    if pick < 0.1:
        goals.add(start)
    elif pick < 0.15:
        goals = set()
    if rng.random() < 0.3:
        goals.add(999)  # a goal the graph does not hold
    return Problem(
        n_actions=n_actions,
        states=tuple(labels),
        base=base,
        term_edges=tuple(term_edges),
        orders=tuple(orders),
        start=start,
        goals=tuple(sorted(goals)),
        horizon=horizon,
        gamma=gamma,
        weights=tuple(weights),
        dag=dag,
    )


def random_problem(rng: np.random.Generator, **kwargs) -> Problem:
    """Everything from ``rng``: for plain seeded sweeps next to the hypothesis tests."""
    gamma = float(rng.choice([0.0, 0.5, 0.9, 1.0, rng.random()]))
    m = int(rng.integers(1, 4))
    weights = [float(rng.choice([1.0, -1.0, 2.0, 0.0, rng.uniform(-5, 5)])) for _ in range(m)]
    kwargs.setdefault("dag", bool(rng.random() < 0.5))
    kwargs.setdefault("rewards", REWARD_KINDS[int(rng.integers(3))])
    return make_problem(rng, gamma=gamma, weights=weights, **kwargs)


@st.composite
def problems(
    draw,
    max_states: int = 7,
    max_horizon: int = 8,
    rewards: str | None = None,
    gammas=GAMMAS,
    weights=WEIGHTS,
    dag: bool | None = None,
    all_terms_full: bool = False,
) -> Problem:
    """γ, the weights, the kind of graph and a seed are drawn by hypothesis; sizes and the
    graph come from the seed, since hypothesis's own draws favour tiny, empty structures (a
    third of its examples would have one state) and we want mostly dense graphs with paths."""
    m = draw(st.integers(1, 3))
    return make_problem(
        np.random.default_rng(draw(st.integers(0, 2**32 - 1))),
        dag=draw(st.booleans()) if dag is None else dag,
        rewards=rewards or draw(st.sampled_from(REWARD_KINDS)),
        gamma=draw(gammas),
        weights=[draw(weights) for _ in range(m)],
        max_states=max_states,
        max_horizon=max_horizon,
        all_terms_full=all_terms_full,
    )


def _reachable_base(base: dict[Key, int], start: int) -> set[int]:
    return reachable({k: (d, ()) for k, d in base.items()}, start)


def reachable(edges: dict[Key, tuple[int, tuple[float, ...]]], start: int) -> set[int]:
    seen, todo = {start}, [start]
    while todo:
        s = todo.pop()
        for (src, _a), (d, _r) in edges.items():
            if src == s and d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def graph_and_objective(p: Problem) -> tuple[Graph, Objective]:
    graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
    return graph, Objective(p.weights, p.goal_array(), p.horizon, p.gamma)


def with_q(p: Problem, seed: int, metas: Sequence[TermMeta] | None = None
           ) -> tuple[Graph, Objective, list[dict[Key, float]]]:
    """The problem's graph with random, tie-prone stored Q-values per term (returned too),
    each term with its ``metas`` entry when given."""
    rng = np.random.default_rng(seed)
    terms, qs = [], []
    for i, (rewards, order) in enumerate(zip(p.term_edges, p.orders, strict=True)):
        q = {k: float(rng.integers(-3, 4)) for k in rewards}
        qs.append(q)
        edges = model_edges(p.base, rewards, order, q=q)
        terms.append(edges if metas is None else replace(edges, meta=metas[i]))
    graph = build_graph(terms, p.n_actions, p.start, p.goal_array())
    return graph, Objective(p.weights, p.goal_array(), p.horizon, p.gamma), qs


def outcome(solver: Callable[..., Solution], graph: Graph, objective: Objective,
            options: SolverOptions | None = None) -> Solution | None:
    """The solver's solution, or ``None`` where it finds no path."""
    try:
        return solver(graph, objective, options)
    except NoPathError:
        return None


def all_paths(p: Problem) -> list[tuple[list[Step], tuple[float, ...]]]:
    """Every path from the start of at most ``horizon`` steps that ends on entering a goal,
    with its per-term discounted returns."""
    adj: dict[int, list[tuple[int, int, tuple[float, ...]]]] = {}
    for (s, a), (d, rs) in p.common.items():
        adj.setdefault(s, []).append((a, d, rs))
    goals = set(p.goals)
    m = len(p.weights)
    found: list[tuple[list[Step], tuple[float, ...]]] = []

    def dfs(s: int, t: int, ret: tuple[float, ...], path: list[Step]) -> None:
        if s in goals:
            found.append((list(path), ret))
            return
        if t == p.horizon:
            return
        for a, d, rs in adj.get(s, []):
            path.append((s, a, d))
            dfs(d, t + 1, tuple(ret[i] + p.gamma**t * rs[i] for i in range(m)), path)
            path.pop()

    dfs(p.start, 0, (0.0,) * m, [])
    return found
