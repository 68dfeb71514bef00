"""The REST contract's bodies (DESIGN.md "The service"), shared by the API and its clients."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

Name = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9][\w.\-]*$")]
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
AlgorithmName = Literal["q-learning", "sarsa", "dqn", "external"]
SolverName = Literal[
    "exact", "ex-zero-discount", "ex-nonzero-discount", "greedy-k", "transfer", "gpi", "scratch"
]
"""``solver`` in ``POST /compose``: the keys of :data:`app.solvers.SOLVERS`."""
MAX_CANDIDATES = 10_000_000
"""The largest enumeration budget a compose may ask for."""


class EnvCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: Name
    n_states: Annotated[int, Field(ge=1, le=MAX_INT64)]
    n_actions: Annotated[int, Field(ge=1, le=MAX_INT32)]
    action_names: list[str] | None = None
    start: StateId = 0
    goals: list[StateId] = Field(default_factory=list)
    horizon: Annotated[int, Field(ge=1, le=MAX_INT32)] = 100
    kind: str | None = None
    params: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> EnvCreate:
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
    model_config = ConfigDict(from_attributes=True)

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
    created_at: UtcDatetime


class ModelCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: Name
    algorithm: AlgorithmName
    gamma: Annotated[float, Field(ge=0.0, le=1.0)]
    alpha: Annotated[float, Field(gt=0.0, le=1.0)] | None = None
    episodes: Int32 | None = None
    seed: Annotated[int, Field(ge=-MAX_INT64 - 1, le=MAX_INT64)] | None = None


class ModelOut(BaseModel):
    id: int
    env: str
    task: str
    algorithm: str
    gamma: float
    alpha: float | None
    episodes: int | None
    seed: int | None
    version: int
    status: Literal["training", "ready"]
    revision: int
    n_edges: int
    created_at: UtcDatetime
    sealed_at: UtcDatetime | None


class IngestResult(BaseModel):
    model: int
    accepted: int
    """Lines stored (a line repeating an edge counts each time)."""


class Term(BaseModel):
    model_config = ConfigDict(extra="forbid")

    model: Annotated[int, Field(ge=1, le=MAX_INT32)]
    weight: Finite = 1.0


class ComposeRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"env": "grid-8", "terms": [{"model": 1, "weight": 1.0},
                                                     {"model": 2, "weight": 1.0}]}]
        },
    )

    env: str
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


class PathStep(BaseModel):
    state: int
    action: int
    action_name: str | None
    next_state: int
    reward: float
    """Composed reward of the step, undiscounted."""


class TermReturn(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    model: int
    task: str
    weight: float
    return_: float = Field(alias="return")


class ComposeStats(BaseModel):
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
    method: str
    iterations: int
    cache_hit: bool
    load_ms: float
    solve_ms: float
    total_ms: float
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


class ComposeResponse(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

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


class Health(BaseModel):
    status: Literal["ok"]
    database: str
