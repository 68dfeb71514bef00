"""``/envs``: registering and reading envs, and the subgraph an env's models span."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.contract.common import (
    MAX_INT32,
    MAX_INT64,
    STRICT,
    Dynamics,
    Name,
    StateId,
    Text,
    UtcDatetime,
    examples,
)

GRID_PARAMS: dict[str, Any] = {"size": 8, "moves": 2, "hazard_seed": 0, "hazard_density": 0.2}
ENV_EXAMPLE: dict[str, Any] = {
    "id": 1, "name": "grid-8", "n_states": 64, "n_actions": 2,
    "action_names": ["right", "down"], "start": 0, "goals": [63], "horizon": 100,
    "kind": "grid", "params": GRID_PARAMS,
    "reward_names": ["path", "gold", "hazard", "step-cost"], "dynamics": "deterministic",
    "created_at": "2026-01-05T09:30:00Z",
}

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

    model_config = examples({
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
