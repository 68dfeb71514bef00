"""Deterministic MDPs with several named reward functions (tasks), and a Gymnasium-shaped env.

A built-in env is small enough to hold its full model as tables: ``next_state[s, a]`` and one
``reward[s, a]`` table per task. Because the MDP is deterministic, ``r(s, a, s')`` is a function
of ``(s, a)`` alone, so a table indexed ``[s, a]`` holds every task's reward exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TabularMDP:
    """The full model of a deterministic env with several tasks."""

    name: str
    kind: str
    next_state: IntArray
    """``[n_states, n_actions]``: the state each action leads to, ``-1`` where the action is
    not available (off the grid, or at a goal): an unavailable action is never a self-loop, so a
    right/down grid stays a DAG."""
    rewards: Mapping[str, FloatArray]
    """task name -> ``[n_states, n_actions]`` reward of taking the action there."""
    start: int
    goals: IntArray
    """Sorted absorbing goal states: an episode ends on entering one."""
    horizon: int
    """The most steps an episode (and a composed path) may take."""
    action_names: tuple[str, ...]
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.rewards)

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``[n_states, n_actions]``: which actions are available."""
        return self.next_state >= 0

    def is_goal(self, state: int) -> bool:
        i = int(np.searchsorted(self.goals, state))
        return i < len(self.goals) and int(self.goals[i]) == state

    def composed_reward(self, weights: Mapping[str, float]) -> FloatArray:
        """The reward table of ``Σ w_i r_i``; unknown task names raise ``KeyError``."""
        total = np.zeros(self.next_state.shape, dtype=np.float64)
        for task, weight in weights.items():
            total += weight * self.rewards[task]
        return total


class TaskEnv:
    """One task of a :class:`TabularMDP` in the Gymnasium shape.

    ``reset(seed=...)`` returns ``(state, info)``; ``step(action)`` returns
    ``(state, reward, terminated, truncated, info)``: terminated on entering a goal,
    truncated once ``horizon`` steps have passed.
    """

    def __init__(self, mdp: TabularMDP, reward: FloatArray) -> None:
        self.mdp = mdp
        self.reward = reward
        self._goal = np.zeros(mdp.n_states, dtype=bool)
        self._goal[mdp.goals] = True
        self._state = mdp.start
        self._steps = 0

    def reset(self, *, seed: int | None = None) -> tuple[int, dict[str, Any]]:
        del seed  # deterministic: the start state is fixed
        self._state = self.mdp.start
        self._steps = 0
        return self._state, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        s = self._state
        # checked before indexing: numpy would read action -1 as the last action
        s2 = int(self.mdp.next_state[s, action]) if 0 <= action < self.mdp.n_actions else -1
        if s2 < 0:
            raise ValueError(f"action {action} is not available in state {s}")
        r = float(self.reward[s, action])
        self._state = s2
        self._steps += 1
        terminated = bool(self._goal[s2])
        truncated = not terminated and self._steps >= self.mdp.horizon
        return s2, r, terminated, truncated, {}
