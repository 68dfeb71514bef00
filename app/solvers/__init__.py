"""Solvers: pure functions from a :class:`~app.graph.Graph` and an objective to a path."""

from collections.abc import Callable

from app.graph import Graph
from app.solvers.baselines import gpi, scratch, transfer
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    SolverTimeout,
)
from app.solvers.dqn_greedy import dqn_greedy, dqn_note
from app.solvers.exact import exact
from app.solvers.exact import warm_up as _warm_up_exact
from app.solvers.greedy_k import greedy_k
from app.solvers.nonzero_discount import ex_nonzero_discount
from app.solvers.nonzero_discount import warm_up as _warm_up_nonzero
from app.solvers.zero_discount import ex_zero_discount

Solver = Callable[[Graph, Objective, SolverOptions], Solution]

SOLVERS: dict[str, Solver] = {
    "exact": exact,
    "ex-zero-discount": ex_zero_discount,
    "ex-nonzero-discount": ex_nonzero_discount,
    "greedy-k": greedy_k,
    "dqn-greedy": dqn_greedy,
    "transfer": transfer,
    "gpi": gpi,
    "scratch": scratch,
}
"""Every solver by its API name (``solver`` in ``POST /compose``)."""


def warm_up() -> None:
    """Compile (or load from numba's cache) every solver's kernels."""
    _warm_up_exact()
    _warm_up_nonzero()


__all__ = [
    "SOLVERS",
    "NoPathError",
    "Objective",
    "Solution",
    "Solver",
    "SolverLimitError",
    "SolverOptions",
    "SolverTimeout",
    "dqn_greedy",
    "dqn_note",
    "ex_nonzero_discount",
    "ex_zero_discount",
    "exact",
    "gpi",
    "greedy_k",
    "scratch",
    "transfer",
    "warm_up",
]
