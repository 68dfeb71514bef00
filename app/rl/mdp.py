"""Deterministic MDPs with several named reward functions (tasks).

A built-in env is small enough to hold its full model as tables: ``next_state[s, a]`` and one
``reward[s, a]`` table per task. Because the MDP is deterministic, ``r(s, a, s')`` is a function
of ``(s, a)`` alone, so a table indexed ``[s, a]`` holds every task's reward exactly. The Gymnasium
env over one is :class:`app.rl.gym_env.TabularEnv`.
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
