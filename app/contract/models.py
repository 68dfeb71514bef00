"""``/models``: models, their edges (NDJSON ingest, pages), dense Q-tables."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from app.contract.common import MAX_INT64, STRICT, AlgorithmName, Int32, Name, UtcDatetime, examples

MODEL_EXAMPLE: dict[str, Any] = {
    "id": 1, "env": "grid-8", "task": "path", "algorithm": "q-learning", "gamma": 0.99,
    "alpha": 0.1, "episodes": 1000, "seed": 0, "version": 1, "status": "ready",
    "revision": 3, "n_edges": 112, "aliases": ["latest", "champion"],
    "created_at": "2026-01-05T09:31:00Z", "sealed_at": "2026-01-05T09:31:04Z",
}
EDGE_EXAMPLE: dict[str, Any] = {"src": 0, "action": 1, "dst": 8, "q": 104.3, "reward": 1.0,
                                "visits": 212}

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
    model_config = examples(MODEL_EXAMPLE)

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

    model_config = examples({"items": [MODEL_EXAMPLE], "next_cursor": "eyJtIjoxfQ"})

    items: list[ModelOut]
    next_cursor: str | None
    """``None`` on the last page."""


class EdgeOut(BaseModel):
    model_config = examples(EDGE_EXAMPLE)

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

    model_config = examples({"model": 1, "items": [EDGE_EXAMPLE],
                              "next_cursor": "eyJlIjpbMCwxLDhdfQ"})

    model: int
    items: list[EdgeOut]
    next_cursor: str | None

class QTableJson(BaseModel):
    """The JSON form of ``PUT /models/{id}/qtable`` (documentation: the route reads the body
    itself, as JSON, ``.npy`` or ``.npz``)."""

    model_config = examples({"q": [[104.3, 102.9], [103.5, 101.0]],
                              "next_state": [[1, 2], [-1, 3]], "reward": [[1.0, 1.0], [None, 1.0]]})

    q: list[list[float]]
    """``q[s][a]``, n_states × n_actions."""
    next_state: list[list[int]] | None = None
    """``next_state[s][a]``, ``-1`` where the action is not available; optional when the env
    is built in."""
    reward: list[list[float | None]] | None = None
    """Optional; ``null`` entries are not known."""

class IngestResult(BaseModel):
    model_config = examples({"model": 1, "accepted": 5000})

    model: int
    accepted: int
    """Lines stored (a line repeating an edge counts each time)."""
