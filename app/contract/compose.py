"""``POST /compose``: one weighted sum, or a batch of weight vectors."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.contract.common import (
    MAX_INT32,
    MAX_INT64,
    STRICT,
    DynamicsSource,
    Finite,
    Int32,
    ModelRefText,
    Name,
    StateId,
    Text,
    examples,
)

MAX_CANDIDATES = 10_000_000
"""The largest enumeration budget a compose may ask for."""

# --- non-linear objectives: a term's name, a reward expression, a utility of the returns ----
# (docs/nonlinear.md; the language is app.core.expressions', the utility solve
# app.solvers.fronts.utility's)

TERM_NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*$"
"""A term's name, as an expression calls it: a Python identifier in ASCII."""
TermName = Annotated[str, Field(min_length=1, max_length=64, pattern=TERM_NAME_PATTERN)]


class ChebyshevUtility(BaseModel):
    """``u(R) = −max_i w_i · (z_i − R_i)``, over the terms in their order."""

    model_config = STRICT

    kind: Literal["chebyshev"]
    weights: list[Finite]
    """``w``: one per term, non-negative, not all zero."""
    ref: list[Finite] | None = None
    """``z``: one per term. Default: the front's utopia point (each term's best return on it)
    plus one."""


UtilitySpec = ChebyshevUtility | Annotated[str, Field(min_length=1)]
"""A Chebyshev utility, or an expression over the terms' names (their returns), which the
request declares ``monotone``."""


class UtilityOut(BaseModel):
    """The utility an answer maximised, and its value there."""

    kind: Literal["chebyshev", "expression"]
    value: float
    """The utility of the answer's per-term returns (expected returns on a stochastic
    model)."""
    weights: list[float] | None = None
    """Chebyshev: ``w``."""
    ref: list[float] | None = None
    """Chebyshev: the reference point used (the request's, or the front's utopia + 1)."""
    expression: str | None = None
    front_points: int
    """The points of the exact Pareto front it was maximised over."""

class Term(BaseModel):
    model_config = STRICT

    name: TermName | None = None
    """What a ``reward`` or ``utility`` expression calls this term. Default: its component,
    else its model's task. Names are unique in a request."""

    model: Annotated[int, Field(ge=1, le=MAX_INT32)] | ModelRefText
    """A model id, or ``task@alias`` within the compose's env (``path@latest``)."""
    component: Name | None = None
    """The reward component of a vector-reward model this term composes (required for such
    a model unless it has only one, refused for a one-reward model)."""
    weight: Finite | None = None
    """Its weight in ``Σ w_i r_i`` (default 1). Left out when the request gives ``weights``
    (a batch) and in ``POST /front``, whose terms are objectives."""


class ComposeRequest(BaseModel):
    model_config = ConfigDict(
        **STRICT,
        json_schema_extra={
            "examples": [
                {"env": "grid-8", "terms": [{"model": 1, "weight": 1.0},
                                            {"model": 2, "weight": 1.0}]},
                {"env": "grid-8", "terms": [{"model": "path@latest", "weight": 1.0},
                                            {"model": "gold@champion", "weight": 2.0}],
                 "solver": "greedy-k", "k": 2},
                {"env": "dst", "terms": [
                    {"model": "explore@latest", "component": "treasure", "weight": 0.7},
                    {"model": "explore@latest", "component": "time", "weight": 0.3}]},
                {"env": "dst", "reward": "where(treasure > 0, treasure ** 2, time)",
                 "terms": [{"model": "explore@latest", "component": "treasure"},
                           {"model": "explore@latest", "component": "time"}]},
                {"env": "dst", "utility": {"kind": "chebyshev", "weights": [0.25, 0.75]},
                 "terms": [{"model": "explore@latest", "component": "treasure"},
                           {"model": "explore@latest", "component": "time"}]},
            ]
        },
    )

    env: Annotated[Text, Field(max_length=200)]
    terms: list[Term]
    start: StateId | None = None
    """Default: the env's start."""
    goals: list[StateId] | None = None
    """Default: the env's goals."""
    solver: str = "exact"
    """A solver's name; the service accepts its registry's
    (:data:`app.service.schemas.SolverName`)."""
    k: Annotated[int, Field(ge=1, le=MAX_INT32)] | None = None
    """greedy-k: actions kept per term at each state (default 1)."""
    max_candidates: Annotated[int, Field(ge=1, le=MAX_CANDIDATES)] | None = None
    """Enumerating solvers (ex-nonzero-discount): the most paths they may enumerate before
    refusing with a 422 naming the limit. Default: the solver's own (100 000)."""
    gamma: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    """The objective's discount (1.0: the paper's cumulative reward)."""
    horizon: Int32 | None = None
    """Most steps of the path. Default: the env's horizon."""
    weights: list[list[Finite]] | None = None
    """A batch: one weight vector a row, over ``terms`` in their order, which then carry no
    ``weight`` (a request with both, or with an empty list, is a 422). The answer is a
    :class:`BatchComposeResponse`, one result per vector, in order. At most
    ``QSTORE_MAX_WEIGHTS`` vectors."""
    seed: Annotated[int, Field(ge=-MAX_INT64 - 1, le=MAX_INT64)] = 0
    """A stochastic model: the seed of the rollout sampled as the answer's ``path`` (the
    policy and its expected returns do not depend on it)."""
    dynamics: DynamicsSource = "recorded"
    """What the terms compose on (:data:`DynamicsSource`)."""
    reward: Annotated[str, Field(min_length=1)] | list[Annotated[str, Field(min_length=1)]] \
        | None = None
    """Instead of weights: a per-step reward, an expression over the terms' names (their
    rewards on each edge), at most 1 000 characters; a list is a batch, one result per
    expression. Only solvers that read only rewards compose it."""
    utility: UtilitySpec | list[UtilitySpec] | None = None
    """Instead of weights: a utility of the terms' returns, maximised over the exact Pareto
    front; a list is a batch over one front, one result per utility."""
    monotone: bool = False
    """Declares every expression ``utility`` non-decreasing in each return (required for
    one; checked on the front's points)."""


Observation = int | float | list[Any]
"""An observation as the env returns it, as JSON (an int, or nested lists of numbers)."""


class PathStep(BaseModel):
    state: int
    action: int
    action_name: str | None
    next_state: int
    reward: float | None
    """Composed reward of the step, undiscounted (``null`` in a ``utility`` answer: a utility
    is of the returns, not a sum of steps). On a stochastic model (a rollout) it is the
    step's expected composed reward ``Σ_i w_i R̂_i(s, a)`` under the estimated model, the same
    whichever successor was drawn: the model keeps each term's mean reward per ``(s, a)``,
    not a reward per outcome (a term may not have seen the drawn one)."""
    observation: Observation | None = None
    """The env's observation of ``state`` (its kind's codec decodes the id), so that the path
    replays in the env itself: ``env.reset()`` gives the first step's, ``env.step(action)``
    the next step's. ``null`` for an env registered by hand (no kind)."""
    next_observation: Observation | None = None
    """The observation of ``next_state`` (the next step's ``observation``; the last step's is
    where the path ends)."""


class PolicyStep(BaseModel):
    """One row of a stochastic model's policy: the action at ``state`` with ``steps_left``
    steps left, or with any number of steps left not in a row of its own (``null``)."""

    state: int
    steps_left: int | None
    action: int
    action_name: str | None = None
    observation: Observation | None = None
    """The env's observation of ``state`` (as in :class:`PathStep`)."""


class TermReturn(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    model: int
    task: str
    weight: float | None
    """``null`` when the request's objective is a ``reward`` or a ``utility``."""
    return_: float = Field(alias="return")
    ref: str | None = None
    """The ``task@alias`` the request named the model by, if it did."""
    component: str | None = None
    """The component of a vector-reward model the term composed."""
    name: str | None = None
    """The term's name: the request's, or under a ``reward`` or ``utility`` its default."""


class GraphReport(BaseModel):
    """The graph a request ran on, and its times: in every compose and front response."""

    states: int
    edges: int
    """Edges every term recorded, reachable from the start: what the solver ran on."""
    edges_per_term: list[int]
    left_out: int
    """Edges some term recorded and another did not (no composed reward exists for them)."""
    conflicts: int
    unreachable: int
    rewards_recovered: list[bool]
    max_residual: list[float | None]
    is_dag: bool
    stochastic: bool = False
    """The env's dynamics are stochastic: ``edges`` counts ``(s, a, s')`` outcomes, and
    ``left_out``, ``conflicts`` (``(s, a)`` whose terms saw different successors) and
    ``unreachable`` count ``(s, a)``."""
    state_actions: int | None = None
    """A stochastic model: the ``(s, a)`` the solver chose among."""
    cache_hit: bool
    load_ms: float
    solve_ms: float
    total_ms: float


class ComposeStats(GraphReport):
    method: str
    iterations: int
    k: int | None = None
    """greedy-k: the k it ran with."""
    edges_kept: int | None = None
    """greedy-k: the edges left after keeping each term's top-k actions per state."""
    candidates: int | None = None
    """Paths (or policies) the solver scored or, for greedy-k on a DAG, that the paper's
    enumeration would have."""
    pruned_pct: float | None = None
    """ex-nonzero-discount: the share of paths its bounds pruned."""
    train_ms: float | None = None
    """scratch: the training time (included in ``solve_ms``)."""
    solver_stats: dict[str, float | int | str | bool | None] = Field(default_factory=dict)
    """Everything the solver reported, by name."""


class TransferSource(BaseModel):
    """The source model whose policy a transfer answer follows."""

    model: int
    task: str
    term: int
    """Its index in the request's ``terms``."""


COMPOSE_RESPONSE_EXAMPLE: dict[str, Any] = {
    "env": "chain-5", "solver": "exact", "start": 0, "gamma": 1.0, "horizon": 10,
    "path": [
        {"state": 0, "action": 1, "action_name": None, "next_state": 2, "reward": 3.0},
        {"state": 2, "action": 0, "action_name": None, "next_state": 4, "reward": 2.0},
    ],
    "return": 5.0,
    "term_returns": [
        {"model": 1, "task": "path", "weight": 1.0, "return": 2.0, "ref": None},
        {"model": 2, "task": "gold", "weight": 1.0, "return": 3.0, "ref": "gold@champion"},
    ],
    "reached_goal": True,
    "guarantee": "optimal over the stored graph (dynamic programming on a DAG)",
    "stats": {
        "states": 5, "edges": 6, "edges_per_term": [6, 6], "left_out": 0, "conflicts": 0,
        "unreachable": 0, "rewards_recovered": [False, False], "max_residual": [None, None],
        "is_dag": True, "method": "dag", "iterations": 1, "cache_hit": False, "load_ms": 0.8,
        "solve_ms": 0.05, "total_ms": 1.9, "solver_stats": {"method": "dag"},
    },
    "source": None,
}


class ComposeResponse(BaseModel):
    model_config = ConfigDict(populate_by_name=True,
                              json_schema_extra={"examples": [COMPOSE_RESPONSE_EXAMPLE]})

    env: str
    solver: str
    start: int
    gamma: float
    horizon: int
    path: list[PathStep]
    return_: float = Field(alias="return")
    term_returns: list[TermReturn]
    reached_goal: bool
    guarantee: str
    stats: ComposeStats
    source: TransferSource | None = None
    """transfer (and gpi when it falls back to it): the source whose policy won."""
    reward: str | None = None
    """The request's ``reward`` expression, when it composed one: ``return`` is its return."""
    utility: UtilityOut | None = None
    """The utility maximised, when the request gave one: ``return`` is its value."""
    policy: list[PolicyStep] | None = None
    """A stochastic model: the policy, one row per state it reaches from the start (and per
    steps left where its action there depends on them); ``path`` is then one rollout of it
    sampled with ``seed`` (its successors drawn under P̂, its rewards each step's expected
    ones), and ``return``, ``term_returns`` and ``reached_goal`` are that rollout's. ``null``
    for a deterministic model, whose answer is its path."""
    expected_return: float | None = None
    """A stochastic model: the policy's expected composed return under the estimated model."""
    expected_returns: list[float] | None = None
    """Per term (in the order of ``terms``), the policy's expected return."""
    min_visits: int | None = None
    """A stochastic model: the least n(s, a) among the ``(s, a)`` the policy takes."""
    goal_probability: float | None = None
    """A stochastic model: the probability under the estimated model of entering a goal
    within the horizon."""


class TermModel(BaseModel):
    """A term's model, as a batch or a front names it once for all its rows."""

    model: int
    task: str
    ref: str | None = None
    """The ``task@alias`` the request named the model by, if it did."""
    component: str | None = None
    """The component of a vector-reward model the term names."""
    name: str | None = None
    """The term's name: the request's, or under a ``reward`` or ``utility`` its default."""


class BatchResult(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    weights: list[float] | None
    """The weight vector; ``null`` in a batch of ``reward`` expressions or of utilities."""
    reward: str | None = None
    """A batch of ``reward`` expressions: this result's."""
    utility: UtilityOut | None = None
    """A batch of utilities: this result's (``return`` is its value)."""
    path: list[PathStep]
    return_: float = Field(alias="return")
    term_returns: list[float]
    """Per term, in the order of ``terms``."""
    reached_goal: bool
    guarantee: str | None = None
    """Only where it differs from the batch's ``guarantee``."""
    policy: list[PolicyStep] | None = None
    """A stochastic model: as in :class:`ComposeResponse`, with the next four."""
    expected_return: float | None = None
    expected_returns: list[float] | None = None
    min_visits: int | None = None
    goal_probability: float | None = None


class BatchStats(GraphReport):
    vectors: int
    method: str
    solver_stats: dict[str, float | int | str | bool | None] = Field(default_factory=dict)
    """What the solver reported for the first vector."""


BATCH_RESPONSE_EXAMPLE: dict[str, Any] = {
    "env": "chain-5", "solver": "exact", "start": 0, "gamma": 1.0, "horizon": 10,
    "terms": [{"model": 1, "task": "path", "ref": None},
              {"model": 2, "task": "gold", "ref": None}],
    "results": [{"weights": [1.0, 0.0], "path": COMPOSE_RESPONSE_EXAMPLE["path"],
                 "return": 2.0, "term_returns": [2.0, 3.0], "reached_goal": True,
                 "guarantee": None}],
    "guarantee": "optimal over the stored graph …",
    "stats": {**{k: v for k, v in COMPOSE_RESPONSE_EXAMPLE["stats"].items()
                 if k != "iterations"}, "vectors": 1},
}


class BatchComposeResponse(BaseModel):
    """``POST /compose`` with ``weights``: one result per weight vector, in order."""

    model_config = examples(BATCH_RESPONSE_EXAMPLE)

    env: str
    solver: str
    start: int
    gamma: float
    horizon: int
    terms: list[TermModel]
    results: list[BatchResult]
    guarantee: str
    stats: BatchStats
