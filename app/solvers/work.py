"""How much work a solver will do on a graph, estimated before it starts.

A compose checks the estimate against ``QSTORE_MAX_SOLVE_WORK`` and refuses past it, instead of
holding a core for minutes. Units are edge relaxations (or enumeration / training steps), each
an upper bound of what the solver may do, from the graph's shape and the request alone:

- dynamic programming over the graph (``exact``, ``greedy-k``, ``dqn-greedy``, ``gpi``,
  ``transfer``, ``ex-zero-discount``): ``|E|`` on a DAG whose longest path fits the horizon
  (one backward pass), else ``horizon × |E|`` (backward induction);

Each solver's entry in :mod:`app.solvers.registry` names its estimate.
- ``ex-nonzero-discount``: that for its bounds, plus its enumeration budget ``max_candidates``
  × the longest a path may be;
- ``scratch``: ``episodes × steps``, the steps of an episode capped by the horizon.
"""

from __future__ import annotations

from app.core.graph import Graph
from app.solvers.baselines import training_config
from app.solvers.common import Objective, SolverOptions


def dp_work(n_edges: int, max_depth: int | None, horizon: int) -> int:
    """One backward pass on a DAG the horizon does not bind, else one per step of it: from
    the graph's shape alone (a compose on an env's own model checks it before the build)."""
    edges = max(n_edges, 1)
    if max_depth is not None and max_depth <= horizon:
        return edges
    return edges * max(horizon, 1)


def dynamic_programming(graph: Graph, objective: Objective, _options: SolverOptions) -> int:
    """:func:`dp_work` of the graph."""
    return dp_work(graph.n_edges, graph.max_depth, int(objective.horizon))


def _path_length(graph: Graph, horizon: int) -> int:
    return max(1, horizon if graph.max_depth is None else min(horizon, graph.max_depth))


def enumeration(graph: Graph, objective: Objective, options: SolverOptions) -> int:
    """The bounds' dynamic programming, then up to ``max_candidates`` paths walked."""
    return (dynamic_programming(graph, objective, options)
            + options.max_candidates * _path_length(graph, int(objective.horizon)))


def training(graph: Graph, objective: Objective, options: SolverOptions) -> int:
    """Episodes × steps; in the env's own model when it has one, episodes run to its
    horizon."""
    steps = (_path_length(graph, int(objective.horizon)) if options.env is None
             else max(options.env.horizon, 1))
    return max(training_config(graph).episodes, 1) * steps
