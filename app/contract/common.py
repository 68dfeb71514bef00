"""The contract's shared types: names, strict bodies, ids, problems, health."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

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

ALIAS_PATTERN = NAME_PATTERN
AliasName = Annotated[str, Field(min_length=1, max_length=200, pattern=ALIAS_PATTERN)]
ModelRefText = Annotated[
    str, Field(min_length=3, max_length=401,
               pattern=r"^[A-Za-z0-9][A-Za-z0-9._\-]*@[A-Za-z0-9][A-Za-z0-9._\-]*$")
]
"""A model named as ``task@alias`` (``path@latest``, ``gold@champion``) within an env."""


def examples(*examples: dict[str, Any]) -> ConfigDict:
    return ConfigDict(json_schema_extra={"examples": list(examples)})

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

class Health(BaseModel):
    model_config = examples({"status": "ok", "database": "sqlite"})

    status: Literal["ok", "warming"]
    database: str
