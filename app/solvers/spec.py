"""What a solver tells the rest of qstore (:class:`SolverSpec`), and the table of them.

Each solver's module ends with its ``SPEC``; :mod:`app.solvers.registry` registers the built-in
ones, in the API's order, and derives from them what the service, the CLI and the lab need.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from pydantic import TypeAdapter

from app.core.graph import FloatArray, Graph
from app.core.graph_stochastic import AnyGraph, StochasticGraph
from app.solvers.common import Objective, Solution, SolverLimitError, SolverOptions
from app.solvers.work import dynamic_programming, stochastic_dp

Solver = Callable[[Graph, Objective, SolverOptions], Solution]
BatchSolver = Callable[[Graph, FloatArray, Objective, SolverOptions], list[Solution]]
"""Solves every row of a weight matrix (the objective gives goals, horizon and γ)."""
WorkEstimate = Callable[[Graph, Objective, SolverOptions], int]
StochasticSolver = Callable[[StochasticGraph, Objective, SolverOptions], Solution]
"""A solver's version for a stochastic model: a policy on P̂ (``Solution.policy``)."""
ShapeLimit = Callable[[int, int | None, int], SolverLimitError | None]
"""Why a solve cannot run on a graph of ``n_states`` whose longest path is ``max_depth``
(``None``: it has a cycle) within ``horizon``; ``None`` if it can."""

ONE_SUCCESSOR = "its derivation assumes one successor per action"
"""Why the solvers that walk paths refuse a stochastic model (each adds its own reason)."""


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
    """Compiles its kernels, for both dynamics (``qstore serve`` runs it at start-up)."""
    work: WorkEstimate = dynamic_programming
    """An upper bound of its work on a graph (:mod:`app.solvers.work`), checked against
    ``QSTORE_MAX_SOLVE_WORK`` before it runs."""
    work_knob: str | None = None
    """The request field besides the horizon that lowers :attr:`work` (the 422 names it)."""
    shape_limit: ShapeLimit | None = None
    """A cap of its own checked on the shape alone, before a graph of the env's own model is
    built."""
    reproduce: bool = False
    """``qstore reproduce`` compares it on every grid setting."""
    batch: BatchSolver | None = None
    """Solves a batch of weight vectors at once (``weights`` in ``POST /compose``); without
    it a batch is solved one vector at a time."""
    stochastic: StochasticSolver | None = None
    """Its version for a stochastic model; ``None``: it refuses one (a 422 saying
    :attr:`deterministic_only`)."""
    stochastic_stats: type | None = None
    """The TypedDict of :attr:`stochastic`'s ``Solution.stats``."""
    deterministic_only: str = "it has no version for a stochastic model"
    """Why it refuses a stochastic model."""

    def __post_init__(self) -> None:
        if (self.stochastic is None) != (self.stochastic_stats is None):
            raise ValueError(f"solver {self.name!r}: a stochastic version comes with its stats "
                             "type, and stats with a version")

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
        return stochastic_dp(graph, objective, graph.n_terms)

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
        (``stochastic``: of :attr:`stochastic_stats`)."""
        kind = self.stochastic_stats if stochastic else self.stats
        if kind is None:
            raise ValueError(f"solver {self.name!r} has no version for a stochastic model")
        TypeAdapter(kind).validate_python(stats, strict=True)


REGISTRY: dict[str, SolverSpec] = {}
"""Every solver by its API name, in the API's order: :mod:`app.solvers.registry` fills it with
the built-in ones when imported (import ``REGISTRY`` from there)."""


def register(spec: SolverSpec) -> SolverSpec:
    """Add a solver (a built-in's, a plugin's, a test's): from then on ``POST /compose``
    accepts its name and the OpenAPI document lists it."""
    if spec.name in REGISTRY:
        raise ValueError(f"a solver {spec.name!r} is already registered")
    REGISTRY[spec.name] = spec
    return spec
