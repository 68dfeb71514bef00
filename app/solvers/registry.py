"""One entry per solver: everything the rest of qstore needs to know of it.

``solver`` in ``POST /compose`` (:data:`app.service.schemas.SolverName`), which solvers get the
env's full model, the guarantee's note for DQN models, the solvers ``qstore reproduce`` compares and
the kernels compiled at start-up all derive from :data:`REGISTRY`: adding a solver is its
module and one entry here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from pydantic import ConfigDict, TypeAdapter, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import NotRequired, TypedDict  # noqa: UP035

from app.core.graph import FloatArray, Graph
from app.core.graph_stochastic import AnyGraph, StochasticGraph
from app.solvers.baselines import gpi, scratch, transfer
from app.solvers.common import Objective, Solution, SolverLimitError, SolverOptions
from app.solvers.dqn_greedy import dqn_greedy
from app.solvers.exact import exact, exact_many
from app.solvers.exact import warm_up as warm_up_exact
from app.solvers.fronts.ccs import ccs, ccs_many
from app.solvers.fronts.ccs import warm_up as warm_up_fronts
from app.solvers.greedy_k import greedy_k
from app.solvers.nonzero_discount import ex_nonzero_discount
from app.solvers.nonzero_discount import warm_up as warm_up_nonzero
from app.solvers.stochastic import exact_stochastic
from app.solvers.stochastic import warm_up as warm_up_stochastic
from app.solvers.stochastic import work as stochastic_work
from app.solvers.stochastic_scratch import scratch_stochastic
from app.solvers.stochastic_sources import (
    gpi_stochastic,
    greedy_k_stochastic,
    transfer_stochastic,
)
from app.solvers.stochastic_sources import warm_up as warm_up_stochastic_sources
from app.solvers.work import dynamic_programming, enumeration, training
from app.solvers.zero_discount import ex_zero_discount

Solver = Callable[[Graph, Objective, SolverOptions], Solution]
BatchSolver = Callable[[Graph, FloatArray, Objective, SolverOptions], list[Solution]]
"""Solves every row of a weight matrix (the objective gives goals, horizon and γ)."""
WorkEstimate = Callable[[Graph, Objective, SolverOptions], int]
StochasticSolver = Callable[[StochasticGraph, Objective, SolverOptions], Solution]
"""A solver's version for a stochastic model: a policy on P̂ (``Solution.policy``)."""

_STRICT = ConfigDict(extra="forbid")


@with_config(_STRICT)
class ExactStats(TypedDict):
    method: str
    """``dag`` or ``backward-induction``."""
    iterations: int
    """Backward passes over the graph."""
    solve_ms: float


@with_config(_STRICT)
class ZeroDiscountStats(TypedDict):
    method: str
    candidates: int
    paths_total: int | float | None
    """Start-to-goal paths of the graph (a float past 2^53, ``None`` with cycles)."""
    pruned_pct: float | None
    stopped: str
    """Why the greedy walk ended: ``goal``, ``horizon``, ``dead-end`` or ``cycle``."""
    optimal_conditions: bool
    solve_ms: float


@with_config(_STRICT)
class NonzeroDiscountStats(TypedDict):
    method: str
    candidates: int
    paths_total: int | float
    pruned_pct: float
    pruned_edges: int
    bounds: str
    """``stored-rewards`` or ``inferred-from-q``."""
    horizon_binds: bool
    bounded_edges_pct: NotRequired[float]
    """With bounds inferred from q: the share of edges whose reward bounds are finite."""
    solve_ms: float


@with_config(_STRICT)
class GreedyKStats(TypedDict):
    k: int
    edges_kept: int
    edges_total: int
    kept_pct: float
    candidates: int | float | None
    method: str | None
    iterations: int | None
    solve_ms: float


@with_config(_STRICT)
class TransferStats(TypedDict):
    method: str
    sources: int
    sources_reaching_goal: int
    source_term: int
    source_model: int | None
    source_task: str | None
    candidates: int
    solve_ms: float


@with_config(_STRICT)
class GpiStats(TypedDict):
    method: str
    sources: int
    sources_reaching_goal: int
    sources_used: NotRequired[int]
    candidates: NotRequired[int]
    fallback: NotRequired[str]
    """``transfer`` when no source policy reaches a goal within the horizon."""
    source_term: NotRequired[int]
    source_model: NotRequired[int | None]
    source_task: NotRequired[str | None]
    solve_ms: float


@with_config(_STRICT)
class ScratchStats(TypedDict):
    method: str
    simulator: str
    """``env`` (the built-in env's full model) or ``stored-graph``."""
    algorithm: str
    alpha: float
    train_gamma: float
    episodes: int
    seed: int | None
    train_ms: float
    off_graph_steps: NotRequired[int]
    solve_ms: float


@with_config(_STRICT)
class CcsStats(TypedDict):
    method: str
    ccs_points: int
    """Points of the convex coverage set the answer was picked from."""
    ccs_cached: bool
    """The CCS was cached (else this compose computed it first)."""
    oracle_calls: int
    """Exact solves OLS made to compute the CCS."""
    solve_ms: float


@with_config(_STRICT)
class StochasticStats(TypedDict):
    """Every solver's stats on a stochastic model (:mod:`app.solvers.stochastic`)."""

    method: str
    """``dag``, ``backward-induction``, ``policy-evaluation`` (transfer) or ``gpi``."""
    goal_probability: float
    """The policy's probability under P̂ of entering a goal within the horizon."""
    policy_rows: int
    solve_ms: float
    iterations: NotRequired[int]
    steps_left_rows: NotRequired[int]
    """exact: the steps-left rows of its policy table (the last serves every steps left
    beyond)."""
    sources: NotRequired[int]
    sources_known: NotRequired[int]
    """transfer, gpi: the source policies whose value under P̂ is known."""
    source_term: NotRequired[int]
    source_model: NotRequired[int | None]
    source_task: NotRequired[str | None]
    candidates: NotRequired[int]
    k: NotRequired[int]
    edges_kept: NotRequired[int]
    """greedy-k: the (s, a) kept."""
    edges_total: NotRequired[int]
    kept_pct: NotRequired[float]
    simulator: NotRequired[str]
    """scratch: ``env`` (the env's own P) or ``stored-graph`` (P̂)."""
    algorithm: NotRequired[str]
    alpha: NotRequired[float]
    train_gamma: NotRequired[float]
    episodes: NotRequired[int]
    seed: NotRequired[int | None]
    train_ms: NotRequired[float]


@dataclass(frozen=True)
class SolverSpec:
    """A solver and what the service must know of it."""

    name: str
    """Its API name, ``solver`` in ``POST /compose``."""
    solve: Solver
    reads_q: bool
    """Its answer depends on the terms' stored q (not only on the stored rewards): then a DQN
    model's q, a network's estimate, voids any claim it makes."""
    needs_env: bool
    """It uses the env's full model (``SolverOptions.env``) when the env is built in."""
    stats: type
    """The TypedDict of its ``Solution.stats``."""
    warm_up: Callable[[], None] | None = None
    """Compiles its kernels (``qstore serve`` runs it at start-up)."""
    work: WorkEstimate = dynamic_programming
    """An upper bound of its work on a graph (:mod:`app.solvers.work`), checked against
    ``QSTORE_MAX_SOLVE_WORK`` before it runs."""
    reproduce: bool = False
    """``qstore reproduce`` compares it on every grid setting."""
    batch: BatchSolver | None = None
    """Solves a batch of weight vectors at once (``weights`` in ``POST /compose``); without
    it a batch is solved one vector at a time."""
    stochastic: StochasticSolver | None = None
    """Its version for a stochastic model; ``None``: it refuses one (a 422 saying
    :attr:`deterministic_only`)."""
    deterministic_only: str = "it has no version for a stochastic model"
    """Why it refuses a stochastic model."""

    @property
    def supports_stochastic(self) -> bool:
        return self.stochastic is not None

    def supports(self, graph: AnyGraph) -> bool:
        """It composes ``graph``: any deterministic one; a stochastic one if it has a version
        for it."""
        return isinstance(graph, Graph) or self.supports_stochastic

    def run(self, graph: AnyGraph, objective: Objective, options: SolverOptions) -> Solution:
        """:attr:`solve`, or :attr:`stochastic` on a stochastic model; a solver without one
        refuses it (:class:`SolverLimitError`, ``limit: "stochastic"``)."""
        if isinstance(graph, Graph):
            return self.solve(graph, objective, options)
        if self.stochastic is None:
            raise SolverLimitError(
                f"solver {self.name!r} does not compose a stochastic model: "
                f"{self.deterministic_only}; use one of "
                f"{', '.join(repr(n) for n, s in REGISTRY.items() if s.supports_stochastic)}",
                limit="stochastic")
        return self.stochastic(graph, objective, options)

    def estimate(self, graph: AnyGraph, objective: Objective, options: SolverOptions) -> int:
        """:attr:`work` on a deterministic graph; on a stochastic one, its dynamic programming
        over the outcomes (with a value column per term)."""
        if isinstance(graph, Graph):
            return self.work(graph, objective, options)
        return stochastic_work(graph, objective, graph.n_terms)

    def solve_many(self, graph: AnyGraph, weights: FloatArray, objective: Objective,
                   options: SolverOptions) -> list[Solution]:
        """Every row of ``weights``: by :attr:`batch`, else one :meth:`run` a row."""
        if self.batch is not None and isinstance(graph, Graph):
            return self.batch(graph, weights, objective, options)
        out = []
        for j, row in enumerate(weights):
            options.check_deadline(self.name, f"after {j} of {len(weights)} weight vectors")
            out.append(self.run(graph, replace(objective, weights=tuple(row.tolist())),
                                options))
        return out

    def check_stats(self, stats: dict[str, object], stochastic: bool = False) -> None:
        """Raise a :class:`pydantic.ValidationError` unless ``stats`` is of :attr:`stats`
        (``stochastic``: of :class:`StochasticStats`)."""
        TypeAdapter(StochasticStats if stochastic else self.stats).validate_python(
            stats, strict=True)


ONE_SUCCESSOR = "its derivation assumes one successor per action"
REGISTRY: dict[str, SolverSpec] = {spec.name: spec for spec in (
    SolverSpec("exact", exact, reads_q=False, needs_env=False, stats=ExactStats,
               warm_up=warm_up_exact, reproduce=True, batch=exact_many,
               stochastic=exact_stochastic),
    SolverSpec("ex-zero-discount", ex_zero_discount, reads_q=True, needs_env=False,
               stats=ZeroDiscountStats, reproduce=True,
               deterministic_only=f"{ONE_SUCCESSOR} (paper Alg. 2: a greedy walk on Σ w_i Q_i "
                                  "follows the one state each action leads to)"),
    # it tightens its visit-count bounds with the env's transitions
    SolverSpec("ex-nonzero-discount", ex_nonzero_discount, reads_q=False, needs_env=True,
               stats=NonzeroDiscountStats, warm_up=warm_up_nonzero, reproduce=True,
               work=enumeration,
               deterministic_only=f"{ONE_SUCCESSOR} (paper Alg. 3–6: BackTrackDAG bounds and "
                                  "ForwardLookUp enumerate paths, and a policy under slip is "
                                  "not a path)"),
    SolverSpec("greedy-k", greedy_k, reads_q=True, needs_env=False, stats=GreedyKStats,
               reproduce=True, stochastic=greedy_k_stochastic),
    # compared by the DQN part of ``qstore reproduce``, on DQN models
    SolverSpec("dqn-greedy", dqn_greedy, reads_q=True, needs_env=False, stats=GreedyKStats,
               deterministic_only=f"{ONE_SUCCESSOR} (the paper's DQN Greedy expands each "
                                  "source's greedy action to the one state it leads to)"),
    SolverSpec("transfer", transfer, reads_q=True, needs_env=False, stats=TransferStats,
               reproduce=True, stochastic=transfer_stochastic),
    SolverSpec("gpi", gpi, reads_q=True, needs_env=False, stats=GpiStats, reproduce=True,
               stochastic=gpi_stochastic),
    # trains in the built-in env (else on the stored graph); reproduce runs it itself as the
    # ground truth
    SolverSpec("scratch", scratch, reads_q=False, needs_env=True, stats=ScratchStats,
               work=training, stochastic=scratch_stochastic),
    # exact's answer from the graph's convex coverage set (OLS over exact), cached per graph;
    # its warm-up compiles the fronts' kernels (Pareto and OLS), which POST /front uses
    SolverSpec("ccs", ccs, reads_q=False, needs_env=False, stats=CcsStats,
               warm_up=warm_up_fronts, batch=ccs_many,
               deterministic_only="its cached front keeps each point's path, not a policy; "
                                  "POST /front with kind 'convex' gives a stochastic model's "
                                  "convex coverage set"),
)}
"""Every solver by its API name."""



def register(spec: SolverSpec) -> SolverSpec:
    """Add a solver whose module lives outside this file (a plugin's, a test's): from then on
    ``POST /compose`` accepts its name and the OpenAPI document lists it. The tuples below are
    of the built-in solvers."""
    if spec.name in REGISTRY:
        raise ValueError(f"a solver {spec.name!r} is already registered")
    REGISTRY[spec.name] = spec
    return spec


STOCHASTIC = tuple(name for name, spec in REGISTRY.items() if spec.supports_stochastic)
"""The solvers that compose a stochastic model."""

SOLVER_NAMES: tuple[str, ...] = tuple(REGISTRY)
SOLVERS: dict[str, Solver] = {name: spec.solve for name, spec in REGISTRY.items()}
"""Every solver's function by its API name."""
NEEDS_ENV = frozenset(name for name, spec in REGISTRY.items() if spec.needs_env)
READS_REWARDS_ONLY = frozenset(name for name, spec in REGISTRY.items() if not spec.reads_q)
"""Solvers whose answer depends on the stored rewards (and the env), never on a term's q —
unless those rewards were themselves recovered from q (a bare Q-table upload)."""
REPRODUCED = tuple(name for name, spec in REGISTRY.items() if spec.reproduce)


def warm_up() -> None:
    """Compile (or load from numba's cache) every solver's kernels."""
    for spec in REGISTRY.values():
        if spec.warm_up is not None:
            spec.warm_up()
    warm_up_stochastic()
    warm_up_stochastic_sources()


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
