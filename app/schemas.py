"""The REST contract's bodies (DESIGN.md "The service"), shared by the API and its clients."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from app.expressions import NAME_PATTERN as EXPRESSION_NAME
from app.solvers.registry import SOLVER_NAMES

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._\-]*$"
"""Names of envs, tasks and aliases: ASCII letters, digits, ``.``, ``_`` and ``-``, so that a
name is its own URL path segment (``Location: /envs/<name>``) with nothing to encode. Names
stored before this rule (any Unicode word character) stay readable: lookups take any text."""
Name = Annotated[str, Field(min_length=1, max_length=200, pattern=NAME_PATTERN)]
Text = Annotated[str, Field(pattern=r"^[^\x00]*$")]
"""Text that PostgreSQL stores as SQLite does: without a NUL character."""
STRICT = ConfigDict(extra="forbid", strict=True)
"""Request bodies: no unknown fields, and no coercion (``false`` is not 0, ``"12"`` not 12,
``true`` not 1.0); an integer is still a valid float."""
Finite = Annotated[float, Field(allow_inf_nan=False)]
MAX_INT32 = 2**31 - 1
"""The largest value of an INTEGER column on every supported database."""
MAX_INT64 = 2**63 - 1
"""The largest value of a BIGINT column."""
StateId = Annotated[int, Field(ge=0, le=MAX_INT64)]
Int32 = Annotated[int, Field(ge=0, le=MAX_INT32)]


def _as_utc(value: datetime) -> datetime:
    # SQLite keeps no time zone: its timestamps are UTC (CURRENT_TIMESTAMP, datetime.now(UTC)).
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


UtcDatetime = Annotated[datetime, AfterValidator(_as_utc)]
"""A timestamp in responses: always with its zone, UTC, on every database."""
Dynamics = Literal["deterministic", "stochastic"]
"""An env's dynamics (a model's are its env's)."""
DynamicsSource = Literal["recorded", "true"]
"""What a compose or a front runs on: ``recorded``, the terms' stored edges (P̂ on a
stochastic env); ``true``, the env's own model, for an env whose kind the server builds
(FrozenLake's ``P``, a grid with ``slip``): each term composes the env's reward its component
(else its model's task) names, and its model's edges are not read."""
AlgorithmName = Literal["q-learning", "sarsa", "dqn", "random", "cover", "external"]
"""``random``: uniform actions (``qstore record --policy random``); ``cover``: directed
exploration (``qstore record --policy cover``); ``external``: trained elsewhere."""
if TYPE_CHECKING:
    SolverName = str
else:  # a Literal of the registry's names: the same 422 and OpenAPI enum as a written one
    SolverName = Literal[SOLVER_NAMES]
"""``solver`` in ``POST /compose``: the names in :data:`app.solvers.registry.REGISTRY`."""
MAX_CANDIDATES = 10_000_000
"""The largest enumeration budget a compose may ask for."""
ALIAS_PATTERN = NAME_PATTERN
AliasName = Annotated[str, Field(min_length=1, max_length=200, pattern=ALIAS_PATTERN)]
ModelRefText = Annotated[
    str, Field(min_length=3, max_length=401,
               pattern=r"^[A-Za-z0-9][A-Za-z0-9._\-]*@[A-Za-z0-9][A-Za-z0-9._\-]*$")
]
"""A model named as ``task@alias`` (``path@latest``, ``gold@champion``) within an env."""


def _examples(*examples: dict[str, Any]) -> ConfigDict:
    return ConfigDict(json_schema_extra={"examples": list(examples)})


GRID_PARAMS: dict[str, Any] = {"size": 8, "moves": 2, "hazard_seed": 0, "hazard_density": 0.2}
ENV_EXAMPLE: dict[str, Any] = {
    "id": 1, "name": "grid-8", "n_states": 64, "n_actions": 2,
    "action_names": ["right", "down"], "start": 0, "goals": [63], "horizon": 100,
    "kind": "grid", "params": GRID_PARAMS,
    "reward_names": ["path", "gold", "hazard", "step-cost"], "dynamics": "deterministic",
    "created_at": "2026-01-05T09:30:00Z",
}
MODEL_EXAMPLE: dict[str, Any] = {
    "id": 1, "env": "grid-8", "task": "path", "algorithm": "q-learning", "gamma": 0.99,
    "alpha": 0.1, "episodes": 1000, "seed": 0, "version": 1, "status": "ready",
    "revision": 3, "n_edges": 112, "aliases": ["latest", "champion"],
    "created_at": "2026-01-05T09:31:00Z", "sealed_at": "2026-01-05T09:31:04Z",
}
EDGE_EXAMPLE: dict[str, Any] = {"src": 0, "action": 1, "dst": 8, "q": 104.3, "reward": 1.0,
                                "visits": 212}


class EnvCreate(BaseModel):
    model_config = ConfigDict(
        **STRICT,
        json_schema_extra={"examples": [
            {k: v for k, v in ENV_EXAMPLE.items() if k not in ("id", "created_at")},
            {"name": "chain-5", "n_states": 5, "n_actions": 2, "goals": [4], "horizon": 10},
            {"name": "dst", "kind": "mo-gymnasium", "params": {"id": "deep-sea-treasure-v0"}},
            {"name": "lake", "kind": "gymnasium",
             "params": {"id": "FrozenLake-v1", "kwargs": {"is_slippery": False}}},
        ]},
    )

    name: Name
    n_states: Annotated[int, Field(ge=1, le=MAX_INT64)] | None = None
    """Omitted (with ``n_actions``) for an env of a registered ``kind``: the server builds it
    from ``params`` and fills in every field not given (``GET /envs`` lists the kinds' use)."""
    n_actions: Annotated[int, Field(ge=1, le=MAX_INT32)] | None = None
    action_names: list[Text] | None = None
    start: StateId = 0
    goals: list[StateId] = Field(default_factory=list)
    horizon: Annotated[int, Field(ge=1, le=MAX_INT32)] = 100
    kind: Annotated[Text, Field(max_length=50)] | None = None
    params: dict[str, Any] | None = None
    reward_names: list[Name] | None = None
    """The env's reward components (a vector-reward model's, in order)."""
    dynamics: Dynamics = "deterministic"
    """``stochastic``: an ``(s, a)`` may lead to several states, each edge with its own count
    n(s, a, s'); ``deterministic``: one successor per ``(s, a)``, a second one is refused."""

    @model_validator(mode="after")
    def _consistent(self) -> EnvCreate:
        if self.reward_names is not None and len(set(self.reward_names)) != len(
                self.reward_names):
            raise ValueError("reward_names must be distinct")
        if self.n_states is None or self.n_actions is None:
            if self.n_states is not None or self.n_actions is not None:
                raise ValueError("give n_states and n_actions, or neither (an env of a "
                                 "registered kind, built by the server)")
            if self.kind is None:
                raise ValueError("n_states and n_actions are required unless kind names a "
                                 "registered env kind, which the server builds")
            return self
        if self.action_names is not None and len(self.action_names) != self.n_actions:
            raise ValueError(f"action_names has {len(self.action_names)} names for "
                             f"{self.n_actions} actions")
        if self.n_states * self.n_actions > MAX_INT64:
            raise ValueError(f"n_states × n_actions must be at most {MAX_INT64}")
        if self.start >= self.n_states:
            raise ValueError(f"start {self.start} is out of range 0..{self.n_states - 1}")
        bad = [g for g in self.goals if g >= self.n_states]
        if bad:
            raise ValueError(f"goal {bad[0]} is out of range 0..{self.n_states - 1}")
        self.goals = sorted(set(self.goals))
        return self


class EnvOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [ENV_EXAMPLE]})

    id: int
    name: str
    n_states: int
    n_actions: int
    action_names: list[str] | None
    start: int
    goals: list[int]
    horizon: int
    kind: str | None
    params: dict[str, Any] | None
    reward_names: list[str] | None
    dynamics: Dynamics
    created_at: UtcDatetime


MAX_COMPONENTS = 64
"""The most reward components one model may carry."""


def _distinct(names: list[str]) -> list[str]:
    if len(set(names)) != len(names):
        twice = next(n for i, n in enumerate(names) if n in names[:i])
        raise ValueError(f"component {twice!r} is named twice")
    return names


Components = Annotated[
    list[Name], Field(min_length=1, max_length=MAX_COMPONENTS), AfterValidator(_distinct)
]


class ModelCreate(BaseModel):
    model_config = ConfigDict(
        **STRICT,
        json_schema_extra={"examples": [
            {"task": "path", "algorithm": "q-learning", "gamma": 0.99, "alpha": 0.1,
             "episodes": 1000, "seed": 0},
            {"task": "gold", "algorithm": "external", "gamma": 0.9},
            {"task": "explore", "algorithm": "external", "gamma": 1.0,
             "components": ["treasure", "time"]},
        ]},
    )

    task: Name
    algorithm: AlgorithmName
    gamma: Annotated[float, Field(ge=0.0, le=1.0)]
    alpha: Annotated[float, Field(gt=0.0, le=1.0)] | None = None
    episodes: Int32 | None = None
    seed: Annotated[int, Field(ge=-MAX_INT64 - 1, le=MAX_INT64)] | None = None
    components: Components | None = None
    """A vector-reward model's k reward names: each edge line then carries
    ``"reward": [r1, …, rk]`` in this order, and a compose term names one. Absent: one
    reward."""


class ModelOut(BaseModel):
    model_config = _examples(MODEL_EXAMPLE)

    id: int
    env: str
    task: str
    algorithm: str
    gamma: float
    alpha: float | None
    episodes: int | None
    seed: int | None
    components: list[str] | None = None
    """A vector-reward model's reward names; ``None``: one reward."""
    version: int
    status: Literal["training", "ready"]
    revision: int
    n_edges: int
    created_at: UtcDatetime
    sealed_at: UtcDatetime | None
    aliases: list[str] = Field(default_factory=list)
    """Its aliases: ``latest`` if it is its task's newest ready version, and user-set ones."""


class ModelPage(BaseModel):
    """One page of ``GET /models``; pass ``next_cursor`` as ``cursor`` for the next."""

    model_config = _examples({"items": [MODEL_EXAMPLE], "next_cursor": "eyJtIjoxfQ"})

    items: list[ModelOut]
    next_cursor: str | None
    """``None`` on the last page."""


class EdgeOut(BaseModel):
    model_config = _examples(EDGE_EXAMPLE)

    src: int
    action: int
    dst: int
    q: float | None
    """``None``: not stored."""
    reward: float | list[float] | None
    """A vector-reward model's k rewards, in its components' order; ``None``: not stored (a
    bare Q-table), the exact composer recovers it."""
    visits: int
    """On a stochastic env the count n(s, a, s′) of this successor."""


class EdgePage(BaseModel):
    """One page of ``GET /models/{id}/edges``, in ``(src, action, dst)`` order."""

    model_config = _examples({"model": 1, "items": [EDGE_EXAMPLE],
                              "next_cursor": "eyJlIjpbMCwxLDhdfQ"})

    model: int
    items: list[EdgeOut]
    next_cursor: str | None


class AliasOut(BaseModel):
    model_config = _examples({"env": "grid-8", "task": "gold", "alias": "champion",
                              "model": 2, "version": 1, "status": "ready",
                              "updated_at": "2026-01-05T10:00:00Z"})

    env: str
    task: str
    alias: str
    model: int
    version: int
    status: Literal["training", "ready"]
    updated_at: UtcDatetime | None
    """``None`` for ``latest``, which follows the newest ready version by itself."""


class QTableJson(BaseModel):
    """The JSON form of ``PUT /models/{id}/qtable`` (documentation: the route reads the body
    itself, as JSON, ``.npy`` or ``.npz``)."""

    model_config = _examples({"q": [[104.3, 102.9], [103.5, 101.0]],
                              "next_state": [[1, 2], [-1, 3]], "reward": [[1.0, 1.0], [None, 1.0]]})

    q: list[list[float]]
    """``q[s][a]``, n_states × n_actions."""
    next_state: list[list[int]] | None = None
    """``next_state[s][a]``, ``-1`` where the action is not available; optional when the env
    is built in."""
    reward: list[list[float | None]] | None = None
    """Optional; ``null`` entries are not known."""


class SubgraphLabel(BaseModel):
    """One model's ⟨task, action, q⟩ on an edge (the paper's triplet), with what it stored."""

    model: int
    task: str
    version: int
    action: int
    action_name: str | None
    q: float | None
    reward: float | list[float] | None
    """A vector-reward model's k rewards, in its components' order."""
    visits: int


class SubgraphEdge(BaseModel):
    src: int
    dst: int
    labels: list[SubgraphLabel]


class SubgraphNode(BaseModel):
    state: int
    depth: int
    """Fewest steps from ``start`` over any model's edges."""
    goal: bool


class SubgraphModel(BaseModel):
    id: int
    task: str
    version: int
    status: Literal["training", "ready"]


class Subgraph(BaseModel):
    """The union graph of an env's models reachable from ``start`` within ``depth`` steps,
    every model's ⟨task, action, q⟩ on each edge (the paper's Fig. 2)."""

    model_config = _examples({
        "env": "grid-8", "start": 0, "depth": 1,
        "models": [{"id": 1, "task": "path", "version": 1, "status": "ready"},
                   {"id": 2, "task": "gold", "version": 1, "status": "ready"}],
        "nodes": [{"state": 0, "depth": 0, "goal": False},
                  {"state": 1, "depth": 1, "goal": False},
                  {"state": 8, "depth": 1, "goal": False}],
        "edges": [
            {"src": 0, "dst": 1, "labels": [
                {"model": 1, "task": "path", "version": 1, "action": 0, "action_name": "right",
                 "q": 104.3, "reward": 1.0, "visits": 212},
                {"model": 2, "task": "gold", "version": 1, "action": 0, "action_name": "right",
                 "q": 96.2, "reward": 0.0, "visits": 190}]},
            {"src": 0, "dst": 8, "labels": [
                {"model": 1, "task": "path", "version": 1, "action": 1, "action_name": "down",
                 "q": 104.3, "reward": 1.0, "visits": 201}]},
        ],
    })

    env: str
    start: int
    depth: int
    models: list[SubgraphModel]
    nodes: list[SubgraphNode]
    edges: list[SubgraphEdge]


class Problem(BaseModel):
    """An RFC 9457 problem: every error response. Extension members name what was wrong
    (``field``, ``line``, ``index``, ``model``, ``term``, ``limit``, ``errors``)."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"examples": [{
        "type": "about:blank", "title": "Unprocessable content", "status": 422,
        "detail": "line 3: dst 12 is out of the env's range 0..9", "instance": "/models/1/edges",
        "line": 3, "field": "dst"}]})

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None


class IngestResult(BaseModel):
    model_config = _examples({"model": 1, "accepted": 5000})

    model: int
    accepted: int
    """Lines stored (a line repeating an edge counts each time)."""


# --- non-linear objectives: a term's name, a reward expression, a utility of the returns ----
# (docs/nonlinear.md; the language is app.expressions', the utility solve
# app.solvers.fronts.utility's)

TermName = Annotated[str, Field(min_length=1, max_length=64, pattern=EXPRESSION_NAME)]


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
    solver: SolverName = "exact"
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

    model_config = _examples(BATCH_RESPONSE_EXAMPLE)

    env: str
    solver: str
    start: int
    gamma: float
    horizon: int
    terms: list[TermModel]
    results: list[BatchResult]
    guarantee: str
    stats: BatchStats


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
    """``convex``: ``oracle_calls`` (exact solves), ``rounds``, ``found``; ``pareto``:
    ``layers`` (steps of the recursion), ``vectors_stored``, ``candidates``; ``pareto`` on a
    stochastic env (``method: "policy-enumeration"``): ``policies`` (enumerated), ``known``
    (those that stay on recorded ``(s, a)``)."""


class FrontResponse(BaseModel):
    model_config = _examples({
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


class Health(BaseModel):
    model_config = _examples({"status": "ok", "database": "sqlite"})

    status: Literal["ok", "warming"]
    database: str
