"""ccs: exact's answer from the graph's convex coverage set (OLS over exact), cached per graph.

The solver, its cache and its warm-up live with the fronts it shares them with
(:mod:`app.solvers.fronts.ccs`: ``POST /front`` computes the same sets); this module is its
entry: the stats it reports and what the registry must know.
"""

from __future__ import annotations

from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.solvers.fronts.ccs import ccs, ccs_many, warm_up
from app.solvers.spec import SolverSpec


@with_config(ConfigDict(extra="forbid"))
class CcsStats(TypedDict):
    method: str
    ccs_points: int
    """Points of the convex coverage set the answer was picked from."""
    ccs_cached: bool
    """The CCS was cached (else this compose computed it first)."""
    oracle_calls: int
    """Exact solves OLS made to compute the CCS."""
    solve_ms: float


# its warm-up compiles the fronts' kernels (Pareto and OLS), which POST /front uses
SPEC = SolverSpec("ccs", ccs, reads_q=False, needs_env=False, stats=CcsStats, warm_up=warm_up,
                  batch=ccs_many,
                  deterministic_only="its cached front keeps each point's path, not a policy; "
                                     "POST /front with kind 'convex' gives a stochastic model's "
                                     "convex coverage set")
