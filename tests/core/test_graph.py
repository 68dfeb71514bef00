"""The in-memory compose graph (app/core/graph.py): the join of terms, reachability, levels, and
rewards recovered from the Bellman residual."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import ModelEdges, build_graph, recover_rewards
from tests.randgraphs import Problem, make_problem, model_edges, problems, reachable

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def edge_src(graph) -> np.ndarray:
    """Local source state of every edge, from the CSR offsets."""
    return np.repeat(np.arange(graph.n_states), np.diff(graph.indptr))


def graph_edges(graph) -> dict[tuple[int, int], int]:
    """``(src, action) -> dst`` in env ids."""
    src = graph.states[edge_src(graph)]
    dst = graph.states[graph.dst]
    return {(int(s), int(a)): int(d) for s, a, d in
            zip(src.tolist(), graph.action.tolist(), dst.tolist(), strict=True)}


def has_cycle(edges: dict[tuple[int, int], int], nodes: set[int]) -> bool:
    color: dict[int, int] = {}

    def visit(u: int) -> bool:
        color[u] = 1
        for (s, _a), d in edges.items():
            if s != u:
                continue
            if color.get(d) == 1 or (d not in color and visit(d)):
                return True
        color[u] = 2
        return False

    return any(u not in color and visit(u) for u in nodes)


def longest_from(edges: dict[tuple[int, int], int], start: int) -> int:
    out: dict[int, list[int]] = {}
    for (s, _a), d in edges.items():
        out.setdefault(s, []).append(d)

    def depth(u: int) -> int:
        return max((1 + depth(d) for d in out.get(u, [])), default=0)

    return depth(start)


@FAST
@given(problems())
def test_build_graph_joins_terms_and_keeps_what_the_start_reaches(p: Problem) -> None:
    terms = p.model_edges()
    graph = build_graph(terms, p.n_actions, p.start, p.goal_array())
    common = p.common
    reach = reachable(common, p.start)
    expected = {k: d for k, (d, _r) in common.items() if k[0] in reach}
    got = graph_edges(graph)
    assert got == expected
    # stats
    assert graph.stats.edges_per_term == tuple(len(t) for t in p.term_edges)
    recorded = set().union(*(set(t) for t in p.term_edges))
    assert graph.stats.left_out == len(recorded) - len(common)
    assert graph.stats.conflicts == 0
    assert graph.stats.unreachable == len(common) - len(expected)
    assert graph.stats.recovered == (False,) * len(p.term_edges)
    # every term's own values ride along on its edges
    src = graph.states[edge_src(graph)]
    for i, term in enumerate(p.term_edges):
        for e, (s, a) in enumerate(zip(src.tolist(), graph.action.tolist(), strict=True)):
            assert graph.reward[i, e] == term[(s, a)]
        assert (graph.visits[i] == 1).all() and (graph.q[i] == 0).all()
    assert graph.n_terms == len(p.term_edges)
    # CSR by source, actions ascending within a state
    assert graph.indptr[0] == 0 and graph.indptr[-1] == graph.n_edges
    assert (np.diff(graph.indptr) >= 0).all()
    for i in range(graph.n_states):
        acts = graph.action[graph.indptr[i]:graph.indptr[i + 1]]
        assert (np.diff(acts) > 0).all()
    # states: unique, the start among them, local() the inverse of states
    assert len(set(graph.states.tolist())) == graph.n_states
    assert set(graph.states.tolist()) == reach
    assert graph.states[graph.start] == p.start
    assert graph.local(graph.states).tolist() == list(range(graph.n_states))
    assert graph.local([999, -5]).tolist() == [-1, -1]
    # levels
    cyclic = has_cycle(expected, reach)
    assert graph.is_dag == (not cyclic)
    if cyclic:
        assert graph.levels is None and graph.max_depth is None
        return
    assert graph.levels is not None
    levels = graph.levels
    assert levels[0] == 0 and levels[-1] == graph.n_states
    assert (np.diff(levels) > 0).all()
    level_of = np.repeat(np.arange(len(levels) - 1), np.diff(levels))
    out_degree = np.diff(graph.indptr)
    assert (out_degree[level_of == 0] == 0).all()
    assert (out_degree[level_of > 0] > 0).all()
    # every edge goes down, and each state sits one above its highest successor
    esrc = edge_src(graph)
    assert (level_of[graph.dst] < level_of[esrc]).all()
    assert (graph.dst < esrc).all()  # so ascending local ids are a reverse topological order
    for j in np.flatnonzero(level_of > 0).tolist():
        succ = graph.dst[graph.indptr[j]:graph.indptr[j + 1]]
        assert level_of[j] == 1 + level_of[succ].max()
    assert graph.max_depth == longest_from(expected, p.start)
    assert graph.max_depth == level_of[graph.start]


@FAST
@given(problems(), st.data())
def test_conflicting_destinations_are_counted_and_left_out(p: Problem, data) -> None:
    if len(p.term_edges) < 2:
        return
    terms = p.model_edges()
    # move some destinations of the second term
    t = terms[1]
    flip = np.array(data.draw(st.lists(st.booleans(), min_size=len(t), max_size=len(t))),
                    dtype=bool)
    moved = np.where(flip, t.dst + 1000, t.dst)
    terms[1] = ModelEdges(t.src, t.action, moved, t.q, t.reward, t.visits, t.gamma)
    graph = build_graph(terms, p.n_actions, p.start, p.goal_array())
    keys = list(zip(t.src.tolist(), t.action.tolist(), strict=True))
    common = p.common
    conflicting = {k for k, f in zip(keys, flip.tolist(), strict=True) if f and k in common}
    assert graph.stats.conflicts == len(conflicting)
    kept = {k: v for k, v in common.items() if k not in conflicting}
    reach = reachable(kept, p.start)
    assert graph_edges(graph) == {k: d for k, (d, _r) in kept.items() if k[0] in reach}
    # left_out counts only what some term lacks; a conflict is counted apart
    recorded = set().union(*(set(t) for t in p.term_edges))
    assert graph.stats.left_out == len(recorded) - len(common)


def test_left_out_conflicts_unreachable_by_hand() -> None:
    # term A: 0-a0->1, 0-a1->2, 1-a0->3, 5-a0->6 (5 unreachable)
    # term B: 0-a0->1, 0-a1->4 (conflict), 5-a0->6
    base_a = {(0, 0): 1, (0, 1): 2, (1, 0): 3, (5, 0): 6}
    base_b = {(0, 0): 1, (0, 1): 4, (5, 0): 6}
    a = model_edges(base_a, dict.fromkeys(base_a, 1.0))
    b = model_edges(base_b, dict.fromkeys(base_b, 2.0))
    graph = build_graph([a, b], 2, 0, np.array([1]))
    assert graph.stats.left_out == 1  # (1, 0): recorded by A only
    assert graph.stats.conflicts == 1  # (0, 1): 2 in A, 4 in B
    assert graph.stats.unreachable == 1  # (5, 0)
    assert graph.stats.edges_per_term == (4, 3)
    assert graph_edges(graph) == {(0, 0): 1}
    assert graph.reward.tolist() == [[1.0], [2.0]]
    assert graph.composed_reward([1.0, -3.0]).tolist() == [-5.0]
    with pytest.raises(ValueError):
        graph.composed_reward([1.0])
    with pytest.raises(ValueError):
        build_graph([], 2, 0, np.array([1]))


def test_start_without_edges() -> None:
    empty = model_edges({}, {})
    graph = build_graph([empty], 2, 7, np.array([7]))
    assert graph.n_states == 1 and graph.n_edges == 0
    assert graph.states.tolist() == [7] and graph.start == 0
    assert graph.is_dag and graph.max_depth == 0


# --- rewards from the Bellman residual ---------------------------------------------------------


def bellman_q(base, rewards, goals, gamma: float, dag: bool) -> dict[tuple[int, int], float]:
    """Q(s, a) = r(s, a) + γ max_a' Q(s', a'), 0 bootstrap at goals and at states without
    stored out-edges: exactly by recursion on a DAG, by iterating to a fixed point otherwise."""
    out: dict[int, list[tuple[int, int]]] = {}
    for k in base:
        out.setdefault(k[0], []).append(k)

    def bootstrap(q: dict[tuple[int, int], float], d: int) -> float:
        if d in goals or d not in out:
            return 0.0
        return max(q[k] for k in out[d])

    if dag:
        memo: dict[tuple[int, int], float] = {}

        def value(k: tuple[int, int]) -> float:
            if k not in memo:
                d = base[k]
                nxt = 0.0 if d in goals or d not in out else max(value(j) for j in out[d])
                memo[k] = rewards[k] + gamma * nxt
            return memo[k]

        return {k: value(k) for k in base}
    q = dict.fromkeys(base, 0.0)
    for _ in range(5000):
        new = {k: rewards[k] + gamma * bootstrap(q, base[k]) for k in base}
        if new == q:
            break
        q = new
    return q


@FAST
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]),
       st.sampled_from(["int", "float"]))
def test_recover_rewards_on_an_exact_bellman_q_table(seed, gamma, kind) -> None:
    rng = np.random.default_rng(seed)
    p = make_problem(rng, dag=True, rewards=kind, gamma=1.0, weights=[1.0],
                     all_terms_full=True)
    rewards = p.term_edges[0]
    goals = set(p.goals)
    q = bellman_q(p.base, rewards, goals, gamma, dag=True)
    keys = sorted(rewards)
    truth = np.array([rewards[k] for k in keys])
    # no reward stored at all
    blind = model_edges(p.base, dict.fromkeys(keys, math.nan), gamma=gamma, q=q)
    got, residual = recover_rewards(blind, p.goal_array())
    assert residual is None
    assert np.allclose(got, truth, rtol=0, atol=1e-9)
    # half stored: stored ones kept as they are, the rest recovered, the residual ~0
    half = {k: (rewards[k] if i % 2 else math.nan) for i, k in enumerate(keys)}
    got, residual = recover_rewards(model_edges(p.base, half, gamma=gamma, q=q), p.goal_array())
    assert np.allclose(got, truth, rtol=0, atol=1e-9)
    assert np.array_equal(got[1::2], truth[1::2])
    if len(keys) > 1:
        assert residual is not None and residual < 1e-9
    # through build_graph: the term is marked recovered and its rewards are the true ones
    graph = build_graph([blind], p.n_actions, p.start, p.goal_array())
    assert graph.stats.recovered == (len(keys) > 0,)  # nothing to recover without edges
    src = graph.states[edge_src(graph)]
    for e, (s, a) in enumerate(zip(src.tolist(), graph.action.tolist(), strict=True)):
        assert math.isclose(graph.reward[0, e], rewards[(s, a)], rel_tol=0, abs_tol=1e-9)


@FAST
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.5, 0.9]))
def test_recover_rewards_on_a_cyclic_fixed_point(seed, gamma) -> None:
    rng = np.random.default_rng(seed)
    p = make_problem(rng, dag=False, rewards="int", gamma=1.0, weights=[1.0],
                     all_terms_full=True)
    rewards = p.term_edges[0]
    q = bellman_q(p.base, rewards, set(p.goals), gamma, dag=False)
    keys = sorted(rewards)
    blind = model_edges(p.base, dict.fromkeys(keys, math.nan), gamma=gamma, q=q)
    got, _ = recover_rewards(blind, p.goal_array())
    assert np.allclose(got, [rewards[k] for k in keys], rtol=0, atol=1e-9)


def test_max_residual_reports_how_far_q_is_from_bellman() -> None:
    # chain 0 -> 1 -> 2 (goal), rewards 1 and 2, γ = 0.5: Q(1) = 2, Q(0) = 1 + 0.5 · 2 = 2
    base = {(0, 0): 1, (1, 0): 2}
    q = {(0, 0): 2.0, (1, 0): 2.0}
    exact_q = model_edges(base, {(0, 0): 1.0, (1, 0): math.nan}, gamma=0.5, q=q)
    rewards, residual = recover_rewards(exact_q, np.array([2]))
    assert rewards.tolist() == [1.0, 2.0] and residual == 0.0
    off = model_edges(base, {(0, 0): 1.0, (1, 0): math.nan}, gamma=0.5,
                      q={(0, 0): 2.25, (1, 0): 2.0})
    rewards, residual = recover_rewards(off, np.array([2]))
    assert rewards.tolist() == [1.0, 2.0]  # the stored reward is kept; q disagrees by 0.25
    assert residual == pytest.approx(0.25)
    graph = build_graph([off], 1, 0, np.array([2]))
    assert graph.stats.recovered == (True,)
    (max_residual,) = graph.stats.max_residual
    assert max_residual == pytest.approx(0.25)
    # stored rewards win over the recovered ones (graph edges are in level order: 1's first)
    src = graph.states[edge_src(graph)].tolist()
    assert dict(zip(src, graph.reward[0].tolist(), strict=True)) == {0: 1.0, 1: 2.0}
    # a goal bootstraps 0 even when edges leave it; so does a dst with no stored edges
    through_goal = model_edges({(0, 0): 1, (1, 0): 2}, {(0, 0): math.nan, (1, 0): math.nan},
                               gamma=1.0, q={(0, 0): 3.0, (1, 0): 7.0})
    rewards, _ = recover_rewards(through_goal, np.array([1]))
    assert rewards.tolist() == [3.0, 7.0]
