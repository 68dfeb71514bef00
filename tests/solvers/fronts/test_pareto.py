"""The Pareto front (app/solvers/fronts/pareto.py) against brute-force enumeration of every path on
random small graphs: DAGs and graphs with cycles, 2–4 objectives, γ = 1 and γ < 1."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.graph import ModelEdges, build_graph
from app.solvers import NoPathError, Objective, SolverLimitError
from app.solvers.fronts.pareto import pareto_front
from tests.randgraphs import all_paths, graph_and_objective
from tests.shapes import non_dominated, path_returns, tree
from tests.solvers.fronts.brute import (
    check_paths,
    pareto_subset,
    random_front_problem,
    same_sets,
)


@pytest.mark.parametrize("dag", [True, False])
@pytest.mark.parametrize("m", [2, 3, 4])
def test_pareto_equals_brute_force(dag: bool, m: int) -> None:
    rng = np.random.default_rng(1000 * m + dag)
    nontrivial = 0
    for _ in range(150):
        p = random_front_problem(rng, m, dag)
        graph, objective = graph_and_objective(p)
        paths = all_paths(p)
        if not paths:
            with pytest.raises(NoPathError):
                pareto_front(graph, objective, max_points=10**6, max_work=10**12)
            continue
        front = pareto_front(graph, objective, max_points=10**6, max_work=10**12)
        expected = pareto_subset([r for _, r in paths])
        assert same_sets([pt.returns for pt in front.points], expected), (
            [pt.returns for pt in front.points], expected)
        assert len(front.points) == len(expected)
        check_paths(p, graph, front)
        nontrivial += len(expected) > 1
    assert nontrivial >= 10


def test_caps_are_422s_not_partial_fronts() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        p = random_front_problem(rng, 3, False)
        graph, objective = graph_and_objective(p)
        paths = all_paths(p)
        expected = pareto_subset([r for _, r in paths])
        if len(expected) >= 3:
            break
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=len(expected) - 1, max_work=10**12)
    assert info.value.limit == "max_points"
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=2)
    assert info.value.limit == "max_front_work"


@pytest.mark.parametrize(("branching", "depth"), [(8, 4), (2, 12), (5000, 1)],
                         ids=["tree-8x4", "tree-2x12", "star-5000"])
@pytest.mark.parametrize("loop", [False, True], ids=["dag", "cyclic"])
def test_more_goals_than_the_first_table_holds(branching: int, depth: int, loop: bool) -> None:
    # every goal's {0} is stored before the pass: 4 096 and 5 000 goals overran a fixed
    # 1 024-entry table (heap corruption in the service). The front is the leaves', also with
    # a self-loop at the root that only lowers a return (then the layered recursion runs)
    shape = tree(np.random.default_rng(branching), 2, branching, depth)
    edges, rewards = list(shape.edges), list(shape.rewards)
    if loop:
        edges.append((0, branching, 0))
        rewards.append((-1.0, -1.0))
    src, action, dst = (np.array(c, dtype=np.int64) for c in zip(*edges, strict=True))
    terms = [ModelEdges(src=src, action=action, dst=dst, q=np.zeros(len(src)),
                        reward=np.array([r[i] for r in rewards]),
                        visits=np.ones(len(src), dtype=np.int64), gamma=1.0) for i in range(2)]
    goals = np.array(shape.goals, dtype=np.int64)
    graph = build_graph(terms, branching + 1, shape.start, goals)
    objective = Objective((1.0, 1.0), goals, depth + 1, 1.0)
    front = pareto_front(graph, objective, max_points=10**6, max_work=10**12)
    assert front.stats["method"] == ("backward-induction" if loop else "dag")
    assert {pt.returns for pt in front.points} == non_dominated(path_returns(shape))
