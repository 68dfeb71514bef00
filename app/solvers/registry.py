"""The built-in solvers, in the API's order, and everything the rest of qstore derives from them.

Each solver is one module of :mod:`app.solvers` (both dynamics, its stats, its warm-up) ending
with its ``SPEC`` (:class:`~app.solvers.spec.SolverSpec`); this module registers them. ``solver``
in ``POST /compose`` (:data:`app.service.schemas.SolverName`), which solvers get the env's full
model, the guarantee's note for DQN models, the solvers ``qstore reproduce`` compares and the
kernels compiled at start-up all derive from :data:`REGISTRY`: adding a solver is its module and
one entry in :data:`BUILT_IN`. A plugin (or a test) calls :func:`register` with its own spec.
"""

from __future__ import annotations

from app.core.graph_stochastic import AnyGraph
from app.solvers.ccs import SPEC as CCS
from app.solvers.dqn_greedy import SPEC as DQN_GREEDY
from app.solvers.exact import SPEC as EXACT
from app.solvers.gpi import SPEC as GPI
from app.solvers.greedy_k import SPEC as GREEDY_K
from app.solvers.nonzero_discount import SPEC as NONZERO_DISCOUNT
from app.solvers.scratch import SPEC as SCRATCH
from app.solvers.spec import REGISTRY, BatchSolver, Solver, SolverSpec, register
from app.solvers.transfer import SPEC as TRANSFER
from app.solvers.zero_discount import SPEC as ZERO_DISCOUNT

BUILT_IN: tuple[SolverSpec, ...] = (
    EXACT, ZERO_DISCOUNT, NONZERO_DISCOUNT, GREEDY_K, DQN_GREEDY, TRANSFER, GPI, SCRATCH, CCS)
"""In the API's order (the OpenAPI ``enum``, the 422's list)."""
for _spec in BUILT_IN:
    register(_spec)

STOCHASTIC = tuple(spec.name for spec in BUILT_IN if spec.supports_stochastic)
"""The solvers that compose a stochastic model."""

SOLVER_NAMES: tuple[str, ...] = tuple(spec.name for spec in BUILT_IN)
SOLVERS: dict[str, Solver] = {spec.name: spec.solve for spec in BUILT_IN}
"""Every solver's function by its API name."""
NEEDS_ENV = frozenset(spec.name for spec in BUILT_IN if spec.needs_env)
READS_REWARDS_ONLY = frozenset(spec.name for spec in BUILT_IN if not spec.reads_q)
"""Solvers whose answer depends on the stored rewards (and the env), never on a term's q —
unless those rewards were themselves recovered from q (a bare Q-table upload)."""
REPRODUCED = tuple(spec.name for spec in BUILT_IN if spec.reproduce)


def warm_up() -> None:
    """Compile (or load from numba's cache) every solver's kernels, each warm-up once."""
    for run in dict.fromkeys(spec.warm_up for spec in REGISTRY.values() if spec.warm_up):
        run()


def dqn_note(graph: AnyGraph, solver: str) -> str:
    """What a compose response's ``guarantee`` must add when some terms are DQN models
    (``algorithm == "dqn"``), ``""`` when none is.

    A DQN model's q is a Q-network's estimate, not a converged Q-table, so no optimality is
    claimed for a solver that reads it (:attr:`SolverSpec.reads_q`). Solvers over *stored*
    rewards never read q: ``exact`` and ``ex-nonzero-discount`` stay optimal over the stored
    graph (the composed reward of every stored edge is the env's, recorded in training);
    ``scratch`` trains on those rewards and claims nothing either way. Rewards recovered from a
    DQN's q by the Bellman residual carry the network's error into every solver, so then
    nothing is claimed for any.
    """
    dqn = [i for i, m in enumerate(graph.meta) if m.algorithm == "dqn"]
    if not dqn:
        return ""
    names = ", ".join(
        f"model {graph.meta[i].model_id}" if graph.meta[i].model_id is not None else f"term {i}"
        for i in dqn
    )
    one = len(dqn) == 1
    which = f"{names} {'is a DQN model' if one else 'are DQN models'}"
    its = "its" if one else "their"
    recovered = [i for i in dqn if i < len(graph.stats.recovered) and graph.stats.recovered[i]]
    if recovered:
        return (f"; no optimality is claimed: {which}, with rewards recovered from {its} q, "
                "a Q-network's estimate")
    if not REGISTRY[solver].reads_q:
        return (f"; {which}: {solver} reads only the stored rewards (the env's, recorded in "
                "training), never the network's q, so the statement above holds over the "
                "stored graph; no optimality is claimed for solvers that read a DQN model's q")
    return (f"; no optimality is claimed: {which}, and {solver} reads {its} q, a Q-network's "
            "estimate rather than a converged Q-table")


__all__ = [
    "BUILT_IN",
    "NEEDS_ENV",
    "READS_REWARDS_ONLY",
    "REGISTRY",
    "REPRODUCED",
    "SOLVERS",
    "SOLVER_NAMES",
    "STOCHASTIC",
    "BatchSolver",
    "Solver",
    "SolverSpec",
    "dqn_note",
    "register",
    "warm_up",
]
