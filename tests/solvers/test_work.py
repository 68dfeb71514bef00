"""Solver work estimates (app/solvers/work.py, named by each solver's SPEC): upper bounds
from the graph's shape."""

from __future__ import annotations

import numpy as np

from app.core.graph import TermMeta, build_graph
from app.solvers import Objective, SolverOptions
from app.solvers.registry import REGISTRY
from tests.randgraphs import model_edges

CHAIN = {(0, 0): 1, (1, 0): 2, (2, 0): 3}  # a DAG, longest path 3
LOOP = {(0, 0): 1, (1, 0): 0, (1, 1): 2}  # a cycle 0 <-> 1, exit to 2


def estimate_work(solver, graph, objective, options) -> int:
    return REGISTRY[solver].work(graph, objective, options)


def graph_of(base, episodes=None):
    edges = model_edges(base, dict.fromkeys(base, 1.0))
    edges = type(edges)(edges.src, edges.action, edges.dst, edges.q, edges.reward,
                        edges.visits, 0.9, TermMeta(episodes=episodes))
    return build_graph([edges], 2, 0, np.array([3]))


def test_dynamic_programming_is_one_pass_on_a_dag_and_horizon_passes_otherwise() -> None:
    chain, loop = graph_of(CHAIN), graph_of(LOOP)
    options = SolverOptions()
    for solver in ("exact", "greedy-k", "gpi", "transfer", "dqn-greedy", "ex-zero-discount"):
        assert estimate_work(solver, chain, Objective((1.0,), np.array([3]), 10), options) == 3
        # the horizon binds: backward induction, horizon × |E|
        assert estimate_work(solver, chain, Objective((1.0,), np.array([3]), 2), options) == 6
        assert estimate_work(solver, loop, Objective((1.0,), np.array([2]), 50), options) == 150


def test_enumeration_adds_its_candidates_budget_times_the_path_length() -> None:
    chain = graph_of(CHAIN)
    options = SolverOptions(max_candidates=1000)
    objective = Objective((1.0,), np.array([3]), 10)
    assert estimate_work("ex-nonzero-discount", chain, objective, options) == 3 + 1000 * 3


def test_scratch_is_episodes_times_steps() -> None:
    objective = Objective((1.0,), np.array([3]), 10)
    assert estimate_work("scratch", graph_of(CHAIN, episodes=700), objective,
                         SolverOptions()) == 700 * 3
    assert estimate_work("scratch", graph_of(LOOP, episodes=700), objective,
                         SolverOptions()) == 700 * 10
