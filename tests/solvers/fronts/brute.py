"""Brute force for the front tests: the Pareto and convex-coverage subsets of a set of vectors
(every path's vector of per-term returns is :func:`tests.randgraphs.all_paths`)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from app.core.graph import Graph, ModelEdges, build_graph
from app.solvers import Objective
from tests.randgraphs import Problem, make_problem
from tests.shapes import Shape

TOL = 1e-7


def random_front_problem(rng: np.random.Generator, m: int, dag: bool, **kwargs) -> Problem:
    gamma = float(rng.choice([1.0, 1.0, 0.9, 0.5, rng.random()]))
    return make_problem(rng, dag=dag, rewards=str(rng.choice(["int", "dyadic", "float"])),
                        gamma=gamma, weights=[1.0] * m, **kwargs)


def close(a, b, tol: float = TOL) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= tol * np.maximum(
        1.0, np.maximum(np.abs(a), np.abs(b)))))


def distinct(vectors) -> list[tuple[float, ...]]:
    out: list[tuple[float, ...]] = []
    for v in vectors:
        if not any(close(v, u) for u in out):
            out.append(tuple(v))
    return out


def pareto_subset(vectors) -> list[tuple[float, ...]]:
    vs = distinct(vectors)

    def dominated(v):
        return any(all(u[i] >= v[i] - TOL * max(1, abs(u[i]), abs(v[i])) for i in range(len(v)))
                   and not close(u, v) for u in vs)

    return [v for v in vs if not dominated(v)]


def convex_subset(vectors) -> list[tuple[float, ...]]:
    """The vectors strictly best for some weight in the simplex: an LP per vector,
    ``max t`` s.t. ``w·(v − u) ≥ t`` for every other u, ``w ≥ 0``, ``Σ w = 1``."""
    vs = distinct(vectors)
    if len(vs) == 1:
        return vs
    m = len(vs[0])
    out = []
    scale = max(1.0, max(abs(x) for v in vs for x in v))
    for v in vs:
        others = [u for u in vs if u is not v]
        # variables (w_1..w_m, t): minimise −t
        a_ub = [[-(v[i] - u[i]) / scale for i in range(m)] + [1.0] for u in others]
        res = linprog(c=[0.0] * m + [-1.0], A_ub=a_ub, b_ub=[0.0] * len(others),
                      A_eq=[[1.0] * m + [0.0]], b_eq=[1.0],
                      bounds=[(0, None)] * m + [(None, None)], method="highs")
        assert res.status == 0
        if -res.fun > 1e-9:
            out.append(v)
    return out


def same_sets(a, b) -> bool:
    a, b = distinct(a), distinct(b)
    return len(a) == len(b) and all(any(close(x, y) for y in b) for x in a)


def check_paths(p: Problem, graph, front) -> None:
    """Each point's path is a path over the common edges from the start to a goal within the
    horizon, and attains the point's returns."""
    common = p.common
    goals = set(p.goals)
    for point in front.points:
        states = [int(graph.states[graph.start])]
        ret = np.zeros(len(p.weights))
        assert len(point.edges) <= p.horizon
        for t, e in enumerate(point.edges.tolist()):
            s, a = states[-1], int(graph.action[e])
            assert int(graph.states[graph.src_of(np.array([e]))[0]]) == s
            d, rs = common[(s, a)]
            assert int(graph.states[graph.dst[e]]) == d
            assert s not in goals
            ret += p.gamma**t * np.asarray(rs)
            states.append(d)
        assert states[-1] in goals
        assert close(ret, point.returns), (ret, point.returns)


def shape_graph(shape: Shape, horizon: int | None = None) -> tuple[Graph, Objective]:
    """A shape's graph (one term an objective) and the objective of its front."""
    order = sorted(range(len(shape.edges)), key=lambda i: shape.edges[i][:2])
    src, action, dst = (np.array([shape.edges[i][c] for i in order], dtype=np.int64)
                        for c in range(3))
    terms = [ModelEdges(src=src, action=action, dst=dst, q=np.zeros(len(src)),
                        reward=np.array([shape.rewards[i][k] for i in order]),
                        visits=np.ones(len(src), dtype=np.int64), gamma=1.0)
             for k in range(shape.m)]
    goals = np.array(shape.goals, dtype=np.int64)
    graph = build_graph(terms, shape.n_actions, shape.start, goals)
    return graph, Objective((1.0,) * shape.m, goals,
                            shape.horizon if horizon is None else horizon, 1.0)
