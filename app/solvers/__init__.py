"""Solvers: pure functions from a :class:`~app.graph.Graph` and an objective to a path."""

from collections.abc import Callable

from app.graph import Graph
from app.solvers.common import NoPathError, Objective, Solution, SolverLimitError, SolverOptions
from app.solvers.exact import exact

Solver = Callable[[Graph, Objective, SolverOptions], Solution]

SOLVERS: dict[str, Solver] = {"exact": exact}

__all__ = [
    "SOLVERS",
    "NoPathError",
    "Objective",
    "Solution",
    "Solver",
    "SolverLimitError",
    "SolverOptions",
    "exact",
]
