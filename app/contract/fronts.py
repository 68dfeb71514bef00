"""``POST /front``: every trade-off of two or more objectives."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.contract.common import MAX_INT32, STRICT, DynamicsSource, Finite, Int32, StateId, examples
from app.contract.compose import GraphReport, PolicyStep, Term, TermModel

FrontKind = Literal["convex", "pareto"]


class FrontRequest(BaseModel):
    model_config = ConfigDict(
        **STRICT,
        json_schema_extra={"examples": [
            {"env": "dst", "terms": [{"model": "treasure@latest"}, {"model": "time@latest"}],
             "kind": "pareto"},
            {"env": "grid-8", "terms": [{"model": 1}, {"model": 2}, {"model": 3}],
             "kind": "convex", "max_points": 100},
        ]},
    )

    env: str
    terms: list[Term]
    """The objectives, one a term, without weights (at least 2)."""
    kind: FrontKind
    """``convex``: the convex coverage set, by OLS with ``exact`` as its oracle; ``pareto``:
    every Pareto-optimal return vector, by multi-objective dynamic programming. On a
    stochastic env ``convex`` is over every policy's expected returns, ``pareto`` over the
    deterministic stationary policies' only (an action per state, enumerated; not the front
    over every policy: one whose action depends on the steps left may lie outside it, as the
    ``guarantee`` says)."""
    start: StateId | None = None
    goals: list[StateId] | None = None
    horizon: Int32 | None = None
    gamma: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    max_points: Annotated[int, Field(ge=1, le=MAX_INT32)] | None = None
    """More points than this is a 422 (never a partial front). Default and cap:
    ``QSTORE_MAX_FRONT_POINTS``."""
    ref_point: list[Finite] | None = None
    """The hypervolume's reference point, one value a term. Default: one below the front's
    worst value on every objective."""
    dynamics: DynamicsSource = "recorded"
    """What the objectives are computed on (:data:`DynamicsSource`), as in ``POST /compose``."""


class FrontStep(BaseModel):
    state: int
    action: int
    action_name: str | None
    next_state: int
    rewards: list[float]
    """Each term's reward of the step, undiscounted (a stochastic model's rollout: its
    expected reward ``R̂_i(s, a)``, as :class:`PathStep`'s)."""


class FrontPointOut(BaseModel):
    returns: list[float]
    """Per term, discounted by ``gamma``: the objectives' values."""
    path: list[FrontStep]
    weight: list[float] | None = None
    """``convex``: a weight vector at which this point is optimal (a corner weight of OLS)."""
    policy: list[PolicyStep] | None = None
    """A stochastic model: the policy whose expected returns ``returns`` are (``path`` is one
    rollout of it)."""


class FrontMetricsOut(BaseModel):
    hypervolume: float | None
    """From ``ref_point``, by pymoo (``None`` without the extra ``fronts``)."""
    ref_point: list[float]
    eum: float | None
    """Expected utility over ``eum_weights`` weight vectors equally spaced on the simplex
    (morl-baselines' EUM)."""
    eum_weights: int
    sparsity: float
    """PGMORL's sparsity: squared gaps between neighbouring values, per objective."""
    note: str | None = None


class FrontStats(GraphReport):
    method: str
    points: int
    solver_stats: dict[str, float | int | str | bool | None] = Field(default_factory=dict)
    """``convex``: ``oracle_calls`` (exact solves), ``rounds``, ``found``, ``work`` (units
    counted against ``QSTORE_MAX_FRONT_WORK``); ``pareto``: ``layers`` (steps of the
    recursion), ``vectors_stored``, ``candidates``, ``work``; ``pareto`` on a
    stochastic env (``method: "policy-enumeration"``): ``policies`` (enumerated), ``known``
    (those that stay on recorded ``(s, a)``)."""


class FrontResponse(BaseModel):
    model_config = examples({
        "env": "dst", "kind": "pareto", "start": 0, "gamma": 1.0, "horizon": 100,
        "terms": [{"model": 1, "task": "treasure", "ref": "treasure@latest"},
                  {"model": 2, "task": "time", "ref": "time@latest"}],
        "points": [{"returns": [0.7, -1.0], "weight": None, "path": [
            {"state": 0, "action": 1, "action_name": "down", "next_state": 11,
             "rewards": [0.7, -1.0]}]}],
        "guarantee": "exact over the stored graph: every Pareto-optimal vector …",
        "metrics": {"hypervolume": 0.7, "ref_point": [-0.3, -2.0], "eum": 0.2,
                    "eum_weights": 50, "sparsity": 0.0, "note": None},
        "stats": {"states": 110, "edges": 400, "edges_per_term": [400, 400], "left_out": 0,
                  "conflicts": 0, "unreachable": 0, "rewards_recovered": [False, False],
                  "max_residual": [None, None], "is_dag": False, "cache_hit": True,
                  "load_ms": 0.0, "solve_ms": 3.1, "total_ms": 4.0,
                  "method": "backward-induction", "points": 1, "solver_stats": {}},
    })

    env: str
    kind: FrontKind
    start: int
    gamma: float
    horizon: int
    terms: list[TermModel]
    points: list[FrontPointOut]
    guarantee: str
    metrics: FrontMetricsOut
    stats: FrontStats
