"""Non-linear objectives on random small graphs (DAGs and cycles, 1–3 terms), against
brute-force path enumeration: a per-step reward expression composed as one more term by the
solvers that read only rewards, and Chebyshev and monotone utilities maximised over the exact
Pareto front."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.expressions import parse
from app.service.nonlinear import expression_rewards, with_reward
from app.solvers.exact import exact
from app.solvers.fronts.utility import Chebyshev, ExpressionUtility, exact_front, maximise
from app.solvers.nonzero_discount import ex_nonzero_discount
from tests.randgraphs import all_paths, graph_and_objective, outcome, random_problem
from tests.solvers.fronts.brute import close

EXPRESSIONS = ["min(t0, t1)", "t0 * t1", "where(t0 > 0, t0, 2 * t0)",
               "max(t0, t1) - abs(t0 - t1) ** 2 / 3", "where(t1 <= -1 or t0 > 3, t0 + t1, 0)"]


def names(m: int) -> list[str]:
    return [f"t{i}" for i in range(m)]


def path_value(p, expression, path) -> float:
    m = len(p.weights)
    rewards = np.array([p.common[(s, a)][1] for s, a, _ in path]).reshape(len(path), m)
    steps = parse(expression).evaluate(dict(zip(names(m), rewards.T, strict=True)))
    return float(steps @ p.gamma ** np.arange(len(path)))


@pytest.mark.parametrize("seed", range(6))
def test_a_reward_expression_is_optimal_over_every_path(seed) -> None:
    rng = np.random.default_rng(seed)
    checked = {True: 0, False: 0}
    for _ in range(60):
        p = random_problem(rng)
        m = len(p.weights)
        if m == 1:
            p = replace(p, weights=(1.0, 1.0), term_edges=(*p.term_edges, p.term_edges[0]),
                        orders=(*p.orders, p.orders[0]))
            m = 2
        graph, objective = graph_and_objective(p)
        objective = replace(objective, weights=(0.0,) * m + (1.0,))
        paths = all_paths(p)
        for text in EXPRESSIONS:
            expression = parse(text)
            rc = expression_rewards(graph, expression, names(m), objective, "reward")
            sol = outcome(exact, with_reward(graph, rc), objective)
            assert (sol is None) == (not paths)
            if sol is None:
                continue
            assert close(sol.ret, max(path_value(p, text, path) for path, _ in paths)), text
            assert len(sol.term_returns) == m + 1 and close(sol.term_returns[-1], sol.ret)
            if graph.is_dag:
                other = outcome(ex_nonzero_discount, with_reward(graph, rc), objective)
                assert other is not None and close(other.ret, sol.ret)
            checked[graph.is_dag] += 1
    assert checked[True] and checked[False]


@pytest.mark.parametrize("seed", range(6))
def test_utilities_are_optimal_over_every_path(seed) -> None:
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for _ in range(60):
        p = random_problem(rng)
        paths = all_paths(p)
        if not paths:
            continue
        m = len(p.weights)
        graph, objective = graph_and_objective(p)
        front = exact_front(graph, objective, max_points=10_000, max_work=10**12)
        vectors = np.array([r for _, r in paths])
        w = rng.dirichlet(np.ones(m))
        ref = vectors.max(axis=0) + rng.uniform(-3, 3, m)
        for utility, want in (
            (Chebyshev(tuple(w.tolist()), tuple(ref.tolist())),
             (-np.max(w * (ref - vectors), axis=1)).max()),
            (Chebyshev(tuple(w.tolist())),
             (-np.max(w * (vectors.max(axis=0) + 1 - vectors), axis=1)).max()),
            (ExpressionUtility(parse(" + ".join(f"min(t{i}, {i})" for i in range(m))),
                               tuple(names(m))),
             sum(np.minimum(vectors[:, i], i) for i in range(m)).max()),
        ):
            best = maximise(utility, front)
            assert close(best.value, float(want)), (utility, best, want)
        checked += 1
    assert checked >= 20
