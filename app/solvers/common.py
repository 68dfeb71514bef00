"""What every solver takes and returns: an objective on a :class:`Graph`, and a path."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.graph import FloatArray, Graph, IntArray, LocalIds
from app.core.graph_stochastic import AnyGraph
from app.core.mdp import EnvModel


class NoPathError(ValueError):
    """No path from the start reaches a goal within the horizon over the stored edges."""


class SolverLimitError(ValueError):
    """The solver would exceed one of its work limits; ``limit`` names it, ``extra`` holds
    the problem's other members (the cap's value, the work done)."""

    def __init__(self, message: str, limit: str, **extra: int | float | str) -> None:
        super().__init__(message)
        self.limit = limit
        self.extra = extra


class SolverTimeout(SolverLimitError):
    """The solver ran past :attr:`SolverOptions.deadline`."""

    def __init__(self, solver: str, where: str) -> None:
        super().__init__(
            f"{solver} ran out of its time budget ({where}): lower the horizon, the "
            "enumeration budget or the episodes, or use solver 'exact'",
            limit="solver_timeout",
        )


@dataclass(frozen=True)
class Objective:
    """Maximise ``Σ_t γ^t · Σ_i w_i r_i(s_t, a_t)`` over paths of at most ``horizon`` steps
    from the graph's start that end on entering a goal (goals are absorbing)."""

    weights: tuple[float, ...]
    goals: IntArray
    """Env state ids."""
    horizon: int
    gamma: float = 1.0

    def __post_init__(self) -> None:
        # the compiled solver kernels index V_0..V_horizon without bounds checks
        if self.horizon < 0:
            raise ValueError(f"horizon must be ≥ 0, got {self.horizon}")

    def goal_mask(self, graph: LocalIds) -> NDArray[np.bool_]:
        mask = np.zeros(graph.n_states, dtype=bool)
        local = graph.local(self.goals)
        mask[local[local >= 0]] = True
        return mask


@dataclass(frozen=True)
class SolverOptions:
    """Knobs some solvers take; each ignores what it does not use."""

    k: int | None = None
    """Greedy-k: actions kept per term at each state (default 1)."""
    max_candidates: int = 100_000
    """Enumerating solvers: the most paths they may enumerate before refusing."""
    env: EnvModel | None = None
    """The env's full model when it is built in (training from scratch needs a simulator): a
    stochastic env's is a :class:`~app.core.mdp.StochasticMDP`."""
    max_front_points: int = 10_000
    """Front solvers (and ``ccs``): the most points a front may have before refusing."""
    max_oracle_calls: int = 100_000
    """OLS (and ``ccs``): the most exact solves it may make before refusing."""
    max_front_work: int = 300_000_000
    """OLS (and ``ccs``): the most work, in edge relaxations of its exact solves, it may do
    before refusing (the Pareto front's kernel takes it as an argument)."""
    seed: int = 0
    """A stochastic model's answer samples one rollout of its policy with this seed."""
    deadline: float | None = None
    """A :func:`time.monotonic` instant past which a solver stops with :class:`SolverTimeout`
    (checked where cheap: inside ex-nonzero-discount's enumeration, every episode of scratch's
    training, and between phases)."""

    def check_deadline(self, solver: str, where: str) -> None:
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise SolverTimeout(solver, where)


@dataclass(frozen=True)
class Policy:
    """A policy on a stochastic model, one row per state it reaches from the start (with
    positive probability under P̂): the action at state ``states[j]`` with ``k`` steps left is
    that of its row with ``steps_left == k`` if it has one, else that of its row with
    ``steps_left == -1`` (any steps left). Rows with a ``steps_left`` exist only where the
    action there differs from the state's other row's."""

    states: IntArray
    """Env state ids, ascending."""
    steps_left: IntArray
    """``-1``: any."""
    actions: IntArray
    expected_return: float
    """``E[Σ_t γ^t r_c]`` over at most ``horizon`` steps, stopping at a goal, under P̂."""
    expected_returns: tuple[float, ...]
    """The same per term."""
    min_visits: int | None
    """The least n(s, a) among the ``(s, a)`` the policy takes (``None``: it takes none)."""
    goal_probability: float
    """The probability under P̂ of entering a goal within the horizon."""


@dataclass(frozen=True)
class Solution:
    """A path (edge indices into the graph), its composed and per-term returns; on a
    stochastic model, one sampled rollout of :attr:`policy` (edge indices are outcomes)."""

    edges: IntArray
    states: IntArray
    """Env state ids visited, ``len(edges) + 1`` of them."""
    actions: IntArray
    step_rewards: FloatArray
    """Composed, undiscounted reward of each step."""
    ret: float
    term_returns: tuple[float, ...]
    reached_goal: bool
    solver: str
    guarantee: str
    stats: dict[str, float | int | str | bool | None] = field(default_factory=dict)
    policy: Policy | None = None
    """A stochastic model's answer: the policy the rollout follows, with its expectations."""


def composed_rewards(graph: AnyGraph, objective: Objective) -> FloatArray:
    """``r_c`` on every edge, refusing weights so large that it overflows."""
    rc = graph.composed_reward(objective.weights)
    if not np.isfinite(rc).all():
        raise SolverLimitError(
            "the weighted rewards overflow a float64: scale the weights down", limit="overflow"
        )
    return rc


@njit(nogil=True, cache=True)
def score_steps(
    flat: IntArray, offsets: IntArray, reward: FloatArray, weights: FloatArray, gamma: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each path's composed reward per step (undiscounted), its composed return and its
    per-term returns (discounted), summed step by step in one fixed order: a path scores the
    same, to the bit, alone or in a batch."""
    m = reward.shape[0]
    k = len(offsets) - 1
    steps = np.empty(len(flat))
    rets = np.zeros(k)
    terms = np.zeros((k, m))
    for j in range(k):
        discount = 1.0
        for p in range(offsets[j], offsets[j + 1]):
            e = flat[p]
            r = 0.0
            for i in range(m):
                r += weights[j, i] * reward[i, e]
                terms[j, i] += discount * reward[i, e]
            steps[p] = r
            rets[j] += discount * r
            discount *= gamma
    return steps, rets, terms


def score_path(
    graph: Graph,
    edges: Sequence[int] | IntArray,
    objective: Objective,
    *,
    solver: str,
    guarantee: str,
    stats: dict[str, float | int | str | bool | None] | None = None,
    goal: NDArray[np.bool_] | None = None,
) -> Solution:
    """Turn a sequence of edge indices into a :class:`Solution` with its returns
    (``goal``: the objective's goal mask, if the caller has it already)."""
    idx = np.asarray(edges, dtype=np.int64)
    local_states = np.empty(len(idx) + 1, dtype=np.int64)
    local_states[0] = graph.start
    local_states[1:] = graph.dst[idx]
    if len(idx) and not np.array_equal(graph.src_of(idx), local_states[:-1]):
        raise AssertionError(f"{solver}: its edges do not form a path from the start")
    weights = np.asarray(objective.weights, dtype=np.float64).reshape(1, graph.n_terms)
    step_rewards, ret, per_term = score_steps(idx, np.array([0, len(idx)], dtype=np.int64),
                                              graph.reward, weights, float(objective.gamma))
    goal = objective.goal_mask(graph) if goal is None else goal
    return Solution(
        edges=idx,
        states=graph.states[local_states],
        actions=graph.action[idx],
        step_rewards=step_rewards,
        ret=float(ret[0]),
        term_returns=tuple(per_term[0].tolist()),
        reached_goal=bool(goal[local_states[-1]]),
        solver=solver,
        guarantee=guarantee,
        stats=dict(stats or {}),
    )
