"""How much work a solver will do on a graph, estimated before it starts.

A compose checks the estimate against ``QSTORE_MAX_SOLVE_WORK`` and refuses past it, instead of
holding a core for minutes. Units are edge relaxations (or enumeration / training steps), each
an upper bound of what the solver may do, from the graph's shape and the request alone. Each
solver's ``SPEC`` names its estimate (:attr:`~app.solvers.spec.SolverSpec.work`); the default,
here, is dynamic programming over the graph (``exact``, ``greedy-k``, ``dqn-greedy``, ``gpi``,
``transfer``, ``ex-zero-discount``): ``|E|`` on a DAG whose longest path fits the horizon (one
backward pass), else ``horizon × |E|`` (backward induction). A solver that works otherwise
keeps its estimate in its module: ``ex-nonzero-discount``'s adds its enumeration budget,
``scratch``'s counts training steps. On a stochastic model every solver's is
:func:`stochastic_dp`.
"""

from __future__ import annotations

from app.core.graph import Graph
from app.core.graph_stochastic import StochasticGraph
from app.solvers.common import Objective, SolverOptions
from app.solvers.policy_table import one_pass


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


def path_length(graph: Graph, horizon: int) -> int:
    """The most steps a path of the graph may take within ``horizon``."""
    return max(1, horizon if graph.max_depth is None else min(horizon, graph.max_depth))


def stochastic_dp(graph: StochasticGraph, objective: Objective, terms: int) -> int:
    """Outcomes × steps × (the DP, the forward pass and ``terms`` value columns)."""
    h = int(objective.horizon)
    steps = min(h, graph.max_depth + 1) if one_pass(graph, h) and graph.max_depth is not None \
        else h
    return max(graph.n_edges, 1) * max(steps, 1) * (terms + 2)
