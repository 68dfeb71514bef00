"""Greedy-k (app/solvers/greedy_k.py): per-state top-k of each term's Q, then the best path.

The kept edges are checked against a plain-Python top-k; ``k ≥ n_actions`` must equal exact
(on DAGs, and on graphs with cycles too since every edge is kept); the return never decreases
with k and never exceeds exact's.
"""

from __future__ import annotations

import math
from math import comb

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig, train_tabular
from app.rl.evaluate import full_graph
from app.rl.recorder import EdgeRecorder
from app.solvers import SOLVERS, NoPathError, Objective, SolverOptions, exact, greedy_k
from app.solvers.greedy_k import top_k_mask
from tests.randgraphs import Problem, model_edges, outcome, problems, with_q

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(problems(dag=True), st.integers(0, 2**32 - 1))
def test_k_equal_n_actions_is_exact_on_dags(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    ref = outcome(exact, graph, objective)
    for k in (p.n_actions, p.n_actions + 3):
        sol = outcome(greedy_k, graph, objective, SolverOptions(k=k))
        assert (sol is None) == (ref is None)
        if sol is not None and ref is not None:
            assert sol.ret == ref.ret
            assert sol.edges.tolist() == ref.edges.tolist()
            assert sol.stats["edges_kept"] == graph.n_edges
            assert sol.solver == "greedy-k"


@SETTINGS
@given(problems(dag=False), st.integers(0, 2**32 - 1))
def test_k_equal_n_actions_is_exact_with_cycles_too(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    ref = outcome(exact, graph, objective)
    sol = outcome(greedy_k, graph, objective, SolverOptions(k=p.n_actions))
    assert (sol is None) == (ref is None)
    if sol is not None and ref is not None:
        assert math.isclose(sol.ret, ref.ret, rel_tol=0, abs_tol=1e-9)


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_kept_edges_are_each_terms_top_k_at_each_state(p: Problem, seed: int) -> None:
    graph, _, _ = with_q(p, seed)
    src = graph.src_of(np.arange(graph.n_edges))
    for k in range(1, p.n_actions + 1):
        expected = set()
        for s in range(graph.n_states):
            edges = list(range(graph.indptr[s], graph.indptr[s + 1]))
            for i in range(graph.n_terms):
                ranked = sorted(edges, key=lambda e, i=i: (-graph.q[i, e], graph.action[e]))
                expected |= set(ranked[:k])
        mask = top_k_mask(graph, k)
        assert set(np.flatnonzero(mask).tolist()) == expected
        # a state with an out-edge keeps one
        kept_src = set(src[mask].tolist())
        assert kept_src == set(src.tolist())


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_return_grows_with_k_and_never_beats_exact(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    ref = outcome(exact, graph, objective)
    previous = None
    for k in range(1, p.n_actions + 1):
        sol = outcome(greedy_k, graph, objective, SolverOptions(k=k))
        if previous is not None:
            assert sol is not None  # kept edges only grow with k
            assert sol.ret >= previous.ret - 1e-9
        if sol is not None:
            assert ref is not None and sol.ret <= ref.ret + 1e-9
            assert sol.reached_goal and len(sol.edges) <= p.horizon
            assert sol.stats["k"] == k
        previous = sol


def one_state(rewards_a, rewards_b, q_a=None, q_b=None):
    """State 0 with one action per reward into the goal 1; two terms."""
    base = {(0, a): 1 for a in range(len(rewards_a))}
    terms = [
        model_edges(base, dict(zip(base, rewards_a, strict=True)),
                    q=dict(zip(base, q_a or rewards_a, strict=True))),
        model_edges(base, dict(zip(base, rewards_b, strict=True)),
                    q=dict(zip(base, q_b or rewards_b, strict=True))),
    ]
    graph = build_graph(terms, len(rewards_a), 0, np.array([1]))
    return graph, Objective((1.0, 1.0), np.array([1]), horizon=3)


def test_k_1_can_miss_the_optimum() -> None:
    # composed rewards (3, 3, 4): the best action is neither term's favourite
    graph, objective = one_state((3.0, 0.0, 2.0), (0.0, 3.0, 2.0))
    assert exact(graph, objective).ret == 4.0
    k1 = greedy_k(graph, objective, SolverOptions(k=1))
    assert k1.ret == 3.0 and k1.actions.tolist() == [0]
    assert k1.stats["edges_kept"] == 2 and k1.stats["candidates"] == 2
    assert "may miss" in k1.guarantee
    k2 = greedy_k(graph, objective, SolverOptions(k=2))
    assert k2.ret == 4.0 and k2.stats["edges_kept"] == 3
    assert greedy_k(graph, objective).stats["k"] == 1  # the default


def test_top_k_is_read_at_each_state_not_the_start() -> None:
    """The paper's code ranks actions by the start state's Q everywhere; at state 1 the term
    prefers action 1, which is the only way to the goal from there."""
    base = {(0, 0): 1, (0, 1): 3, (1, 0): 2, (1, 1): 3}
    rewards = {k: 0.0 for k in base} | {(1, 1): 10.0}
    q = {(0, 0): 10.0, (0, 1): 0.0, (1, 0): 0.0, (1, 1): 10.0}
    graph = build_graph([model_edges(base, rewards, q=q)], 2, 0, np.array([3]))
    sol = greedy_k(graph, Objective((1.0,), np.array([3]), horizon=5), SolverOptions(k=1))
    assert sol.actions.tolist() == [0, 1] and sol.ret == 10.0


def test_no_kept_path_is_a_no_path_error_that_says_so() -> None:
    # the top-1 edge leads to a dead end (state 2); the goal is only via action 1
    base = {(0, 0): 2, (0, 1): 1}
    graph = build_graph([model_edges(base, {(0, 0): 0.0, (0, 1): 0.0},
                                     q={(0, 0): 5.0, (0, 1): 1.0})], 2, 0, np.array([1]))
    objective = Objective((1.0,), np.array([1]), horizon=3)
    with pytest.raises(NoPathError, match="greedy-k keeps with k = 1"):
        greedy_k(graph, objective, SolverOptions(k=1))
    assert greedy_k(graph, objective, SolverOptions(k=2)).ret == 0.0


def test_k_below_1_is_refused() -> None:
    graph, objective = one_state((1.0,), (1.0,))
    with pytest.raises(ValueError):
        greedy_k(graph, objective, SolverOptions(k=0))


def test_full_grid_counts_the_papers_paths() -> None:
    """k = 2 on the full right/down grid keeps every edge; the paper would score every one of
    the C(2W−2, W−1) monotone paths, and the answer is the 3W + 195 optimum."""
    size = 5
    g = make_grid(size)
    graph = full_graph(g, ["path", "gold"])
    objective = Objective((1.0, 1.0), g.goals, g.horizon)
    sol = greedy_k(graph, objective, SolverOptions(k=2))
    assert sol.ret == 3 * size + 195
    assert sol.stats["candidates"] == comb(2 * size - 2, size - 1)
    assert sol.stats["edges_kept"] == graph.n_edges == sol.stats["edges_total"]


@pytest.mark.parametrize("size", [4, 6])
def test_trained_grid_k_2_equals_exact_and_k_1_does_not_beat_it(size: int) -> None:
    g = make_grid(size)
    terms = []
    for seed, task in enumerate(("path", "gold")):
        rec = EdgeRecorder(g.n_states, g.n_actions)
        q = train_tabular(g, g.rewards[task], TabularConfig(episodes=300, seed=seed), rec)
        b = rec.all_edges(q)
        terms.append(b.model_edges(0.99))
    graph = build_graph(terms, g.n_actions, g.start, g.goals)
    objective = Objective((1.0, 1.0), g.goals, g.horizon)
    ref = exact(graph, objective)
    assert greedy_k(graph, objective, SolverOptions(k=2)).ret == ref.ret
    k1 = greedy_k(graph, objective, SolverOptions(k=1))
    assert k1.ret <= ref.ret and k1.reached_goal


def test_registry() -> None:
    assert SOLVERS["greedy-k"] is greedy_k
