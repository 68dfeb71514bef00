"""Scoring paths on an env's full model, greedy rollouts, and the env's true optimum."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from app.core.graph import Graph, ModelEdges, build_graph
from app.core.mdp import FloatArray, TabularMDP
from app.rl.agents import TabularConfig, train_tabular

if TYPE_CHECKING:
    from app.solvers.common import Solution


@dataclass(frozen=True)
class Rollout:
    states: list[int]
    actions: list[int]
    reached_goal: bool


def greedy_rollout(
    mdp: TabularMDP,
    q: FloatArray,
    start: int | None = None,
    *,
    horizon: int | None = None,
    goal: NDArray[np.bool_] | None = None,
    stop_on_loop: bool = False,
) -> Rollout:
    """Follow ``argmax_a Q(s, a)`` over the available actions, ties to the lowest action,
    until a goal (``goal``: a mask, default the env's goals), a dead end or ``horizon`` steps
    (default the env's). With ``stop_on_loop`` it also stops on revisiting a state: a fixed
    greedy policy that does so never leaves the loop."""
    s = mdp.start if start is None else start
    if goal is None:
        goal = np.zeros(mdp.n_states, dtype=bool)
        goal[mdp.goals] = True
    states, actions, seen = [s], [], {s}
    for _ in range(mdp.horizon if horizon is None else horizon):
        if goal[s]:
            break
        valid = mdp.next_state[s] >= 0
        if not valid.any():
            break
        a = int(np.argmax(np.where(valid, q[s], -np.inf)))
        s = int(mdp.next_state[s, a])
        states.append(s)
        actions.append(a)
        if stop_on_loop and s in seen:
            break
        seen.add(s)
    return Rollout(states, actions, bool(goal[s]))


def path_return(
    mdp: TabularMDP,
    states: Sequence[int],
    actions: Sequence[int],
    weights: Mapping[str, float],
    gamma: float = 1.0,
) -> float:
    """``Σ_t γ^t Σ_i w_i r_i(s_t, a_t)`` of a path, checked against the env's transitions."""
    if len(states) != len(actions) + 1:
        raise ValueError(f"a path of {len(actions)} actions visits {len(actions) + 1} states")
    reward = mdp.composed_reward(weights)
    total = 0.0
    for t, (s, a) in enumerate(zip(states, actions, strict=False)):
        # range-checked first: numpy reads -1 as the last row or column, and an unavailable
        # action's -1 must not pass for a next state of -1
        ok = 0 <= s < mdp.n_states and 0 <= a < mdp.n_actions
        s2 = int(mdp.next_state[s, a]) if ok else -1
        if s2 < 0 or s2 != states[t + 1]:
            raise ValueError(f"step {t}: action {a} from {s} does not lead to {states[t + 1]}")
        total += gamma**t * float(reward[s, a])
    return total


def full_graph(mdp: TabularMDP, tasks: Sequence[str], start: int | None = None) -> Graph:
    """Every available transition of the env, one term per task with its true reward."""
    s, a = np.nonzero(mdp.next_state >= 0)
    s, a = s.astype(np.int64), a.astype(np.int64)
    dst = mdp.next_state[s, a]
    zeros = np.zeros(len(s))
    terms = [
        ModelEdges(s, a, dst, zeros, mdp.rewards[t][s, a], np.zeros(len(s), np.int64), 0.0)
        for t in tasks
    ]
    return build_graph(terms, mdp.n_actions, mdp.start if start is None else start, mdp.goals)


def true_optimum(
    mdp: TabularMDP,
    weights: Mapping[str, float],
    gamma: float = 1.0,
    horizon: int | None = None,
) -> Solution:
    """The best path of the env itself (not of a stored graph): the yardstick for regret."""
    # imported here: app.solvers (scratch) imports this module
    from app.solvers.common import Objective
    from app.solvers.exact import exact

    tasks = list(weights)
    graph = full_graph(mdp, tasks)
    objective = Objective(
        weights=tuple(weights[t] for t in tasks),
        goals=mdp.goals,
        horizon=mdp.horizon if horizon is None else horizon,
        gamma=gamma,
    )
    return exact(graph, objective)


@dataclass(frozen=True)
class ScratchResult:
    """Training from scratch on a composed reward (the paper's OriginalImpl), timed."""

    q: FloatArray
    rollout: Rollout
    ret: float
    """Return of the greedy rollout (check ``rollout.reached_goal``)."""
    train_seconds: float
    inference_seconds: float


def train_from_scratch(
    mdp: TabularMDP, weights: Mapping[str, float], config: TabularConfig, gamma: float = 1.0
) -> ScratchResult:
    """Train on ``Σ w_i r_i`` with the sources' hyperparameters, then roll the greedy policy."""
    t0 = time.perf_counter()
    q = train_tabular(mdp, mdp.composed_reward(weights), config)
    t1 = time.perf_counter()
    rollout = greedy_rollout(mdp, q)
    t2 = time.perf_counter()
    ret = path_return(mdp, rollout.states, rollout.actions, weights, gamma)
    return ScratchResult(q, rollout, ret, t1 - t0, t2 - t1)
