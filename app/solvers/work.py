"""How much work a solver will do on a graph, estimated before it starts.

A compose checks the estimate against ``QSTORE_MAX_SOLVE_WORK`` and refuses past it, instead of
holding a core for minutes. Units are edge relaxations (or enumeration / training steps), each
an upper bound of what the solver may do, from the graph's shape and the request alone:

- dynamic programming over the graph (``exact``, ``greedy-k``, ``dqn-greedy``, ``gpi``,
  ``transfer``, ``ex-zero-discount``): ``|E|`` on a DAG whose longest path fits the horizon
  (one backward pass), else ``horizon × |E|`` (backward induction);
- ``ex-nonzero-discount``: that for its bounds, plus its enumeration budget ``max_candidates``
  × the longest a path may be;
- ``scratch``: ``episodes × steps``, the steps of an episode capped by the horizon.
"""

from __future__ import annotations

from app.graph import Graph
from app.solvers.baselines import training_config
from app.solvers.common import Objective, SolverOptions


def _dynamic_programming(graph: Graph, horizon: int) -> int:
    edges = max(graph.n_edges, 1)
    if graph.max_depth is not None and graph.max_depth <= horizon:
        return edges
    return edges * max(horizon, 1)


def _path_length(graph: Graph, horizon: int) -> int:
    return max(1, horizon if graph.max_depth is None else min(horizon, graph.max_depth))


def estimate_work(solver: str, graph: Graph, objective: Objective, options: SolverOptions) -> int:
    """An upper bound of the work ``solver`` does on ``graph`` for ``objective``."""
    h = int(objective.horizon)
    if solver == "scratch":
        # in the env's own model when it has one, episodes run to the env's horizon
        steps = _path_length(graph, h) if options.env is None else max(options.env.horizon, 1)
        return max(training_config(graph).episodes, 1) * steps
    work = _dynamic_programming(graph, h)
    if solver == "ex-nonzero-discount":
        work += options.max_candidates * _path_length(graph, h)
    return work
