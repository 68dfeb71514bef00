"""Solvers: pure functions from a :class:`~app.core.graph.Graph` and an objective to a path (on
a stochastic model, to a policy).

Each solver is one module here, ending with its ``SPEC``: what the service knows of it, which
:mod:`app.solvers.registry` registers."""

from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    SolverTimeout,
)
from app.solvers.dqn_greedy import dqn_greedy
from app.solvers.exact import exact
from app.solvers.gpi import gpi
from app.solvers.greedy_k import greedy_k
from app.solvers.nonzero_discount import ex_nonzero_discount
from app.solvers.registry import REGISTRY, SOLVERS, Solver, SolverSpec, dqn_note, warm_up
from app.solvers.scratch import scratch
from app.solvers.transfer import transfer
from app.solvers.zero_discount import ex_zero_discount

__all__ = [
    "REGISTRY",
    "SOLVERS",
    "NoPathError",
    "Objective",
    "Solution",
    "Solver",
    "SolverLimitError",
    "SolverOptions",
    "SolverSpec",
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
