"""Env models with several named reward functions (tasks): deterministic and stochastic.

A built-in env is small enough to hold its full model as tables. A deterministic one
(:class:`TabularMDP`): ``next_state[s, a]`` and one ``reward[s, a]`` table per task — since
``(s, a)`` fixes ``s'``, ``r(s, a, s')`` is a function of ``(s, a)`` alone. A stochastic one
(:class:`StochasticMDP`): the outcomes ``(s', P(s' | s, a), r(s, a, s'))`` of each ``(s, a)``, as
CSR arrays. The Gymnasium env over either is :class:`app.rl.gym_env.TabularEnv`; expected returns
on a stochastic model are :mod:`app.rl.expected`'s.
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


@dataclass(frozen=True)
class StochasticMDP:
    """The full model of an env whose actions may land in several states (FrozenLake on ice, a
    grid with slip), with several tasks.

    The outcomes of ``(s, a)`` are ``sa_ptr[s·A + a] : sa_ptr[s·A + a + 1]`` of ``dst``,
    ``prob`` and each task's ``rewards`` (CSR by ``(s, a)``, sorted by ``dst`` within one): an
    empty range is an unavailable action, and a goal has none (absorbing, as in
    :class:`TabularMDP`). A reward is the outcome's, ``r(s, a, s')``. A deterministic env is
    the case of one outcome of probability 1 per available ``(s, a)``
    (:meth:`from_tabular`).
    """

    name: str
    kind: str
    sa_ptr: IntArray
    """``[n_states · n_actions + 1]``: where each ``(s, a)``'s outcomes start and end."""
    dst: IntArray
    """``[n_out]``: the next state of each outcome."""
    prob: FloatArray
    """``[n_out]``: its probability, > 0; they sum to 1 over each available ``(s, a)``."""
    rewards: Mapping[str, FloatArray]
    """task name -> ``[n_out]`` reward of each outcome."""
    start: int
    goals: IntArray
    """Sorted absorbing goal states: an episode ends on entering one."""
    horizon: int
    action_names: tuple[str, ...]
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_sa, n_out = len(self.sa_ptr) - 1, len(self.dst)
        if not self.action_names or n_sa < 0 or n_sa % len(self.action_names):
            raise ValueError(f"sa_ptr has {n_sa + 1} entries: not n_states × "
                             f"{len(self.action_names)} actions + 1")
        counts = np.diff(self.sa_ptr)
        if self.sa_ptr[0] != 0 or self.sa_ptr[-1] != n_out or (counts < 0).any():
            raise ValueError("sa_ptr must rise from 0 to the number of outcomes")
        if len(self.prob) != n_out or any(len(r) != n_out for r in self.rewards.values()):
            raise ValueError(f"prob and every reward need one value per outcome ({n_out})")
        if n_out and (self.dst.min() < 0 or self.dst.max() >= self.n_states):
            raise ValueError(f"an outcome's dst is outside 0..{self.n_states - 1}")
        if n_out and not (self.prob > 0).all():
            raise ValueError("every outcome's probability must be > 0")
        total = np.bincount(self.outcome_sa, weights=self.prob, minlength=n_sa)
        off = np.flatnonzero((counts > 0) & (np.abs(total - 1.0) > 1e-9))
        if len(off):
            s, a = divmod(int(off[0]), self.n_actions)
            raise ValueError(f"the outcomes of state {s}, action {a} sum to "
                             f"{float(total[off[0]])!r}, not 1")
        if self.goals.size and self.valid[self.goals].any():
            raise ValueError("a goal has outcomes: goals are absorbing")

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def n_states(self) -> int:
        return (len(self.sa_ptr) - 1) // len(self.action_names)

    @property
    def n_outcomes(self) -> int:
        return len(self.dst)

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.rewards)

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``[n_states, n_actions]``: which actions are available (have outcomes)."""
        return (np.diff(self.sa_ptr) > 0).reshape(self.n_states, self.n_actions)

    @property
    def outcome_sa(self) -> IntArray:
        """``[n_out]``: each outcome's ``s · n_actions + a``."""
        return np.repeat(np.arange(len(self.sa_ptr) - 1, dtype=np.int64), np.diff(self.sa_ptr))

    @property
    def max_successors(self) -> int:
        """The most outcomes of one ``(s, a)`` (b)."""
        return int(np.diff(self.sa_ptr).max(initial=0))

    def outcomes(self, state: int, action: int) -> slice:
        """Where ``(state, action)``'s outcomes are in ``dst``, ``prob`` and the rewards."""
        i = state * self.n_actions + action
        return slice(int(self.sa_ptr[i]), int(self.sa_ptr[i + 1]))

    def is_goal(self, state: int) -> bool:
        i = int(np.searchsorted(self.goals, state))
        return i < len(self.goals) and int(self.goals[i]) == state

    def composed_reward(self, weights: Mapping[str, float]) -> FloatArray:
        """``[n_out]``: the reward of ``Σ w_i r_i`` per outcome; unknown tasks raise
        ``KeyError``."""
        total = np.zeros(self.n_outcomes, dtype=np.float64)
        for task, weight in weights.items():
            total += weight * self.rewards[task]
        return total

    def expected_reward(self, reward: FloatArray) -> FloatArray:
        """``[n_states, n_actions]``: ``Σ_s' P(s' | s, a) · r(s, a, s')`` of a per-outcome
        reward (0 where the action is unavailable)."""
        flat = np.bincount(self.outcome_sa, weights=self.prob * reward,
                           minlength=len(self.sa_ptr) - 1)
        return np.asarray(flat, dtype=np.float64).reshape(self.n_states, self.n_actions)

    def sample(self, state: int, action: int, u: float) -> int:
        """The outcome a uniform draw ``u`` in [0, 1) picks among ``(state, action)``'s (by
        their cumulative probabilities); the action must be available."""
        where = self.outcomes(state, action)
        lo, n = int(where.start), int(where.stop) - int(where.start)
        if n == 1:
            return lo
        cumulative = np.cumsum(self.prob[where])
        k = int(np.searchsorted(cumulative, u * cumulative[-1], side="right"))
        return lo + min(k, n - 1)

    @classmethod
    def from_outcomes(
        cls, *, name: str, kind: str, n_states: int, action_names: tuple[str, ...],
        src: IntArray, action: IntArray, dst: IntArray, prob: FloatArray,
        rewards: Mapping[str, FloatArray], start: int, goals: IntArray, horizon: int,
        params: Mapping[str, Any] | None = None,
    ) -> StochasticMDP:
        """The model of a list of outcomes ``(s, a, s', p, r…)`` in any order. Outcomes of one
        ``(s, a, s')`` are one (their probabilities add), and must agree on every reward. ``p``
        is normalised over each ``(s, a)``, so counts ``n(s, a, s')`` give the empirical model
        ``n(s, a, s') / n(s, a)``."""
        n_actions = len(action_names)
        key = (src.astype(np.int64) * n_actions + action) * n_states + dst
        order = np.argsort(key, kind="stable")
        key = key[order]
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        group = np.cumsum(first) - 1
        merged: dict[str, FloatArray] = {}
        for task, values in rewards.items():
            v = values[order]
            head = v[first][group]
            if not np.array_equal(v, head):
                i = int(np.flatnonzero(v != head)[0])
                s, a = divmod(int(key[i]) // n_states, n_actions)
                raise ValueError(f"state {s}, action {a} reaches {int(key[i]) % n_states} with "
                                 f"two {task} rewards ({head[i]!r} and {v[i]!r}): a reward "
                                 "must be a function of (s, a, s')")
            merged[task] = np.ascontiguousarray(v[first], dtype=np.float64)
        p = np.bincount(group, weights=prob[order]) if len(key) else np.zeros(0)
        sa = key[first] // n_states
        sa_ptr = np.zeros(n_states * n_actions + 1, dtype=np.int64)
        np.cumsum(np.bincount(sa, minlength=n_states * n_actions), out=sa_ptr[1:])
        total = np.bincount(sa, weights=p, minlength=n_states * n_actions)[sa]
        return cls(name=name, kind=kind, sa_ptr=sa_ptr, dst=key[first] % n_states,
                   prob=p / total, rewards=merged, start=start,
                   goals=np.unique(goals).astype(np.int64), horizon=horizon,
                   action_names=tuple(action_names), params=dict(params or {}))

    @classmethod
    def from_tabular(cls, mdp: TabularMDP) -> StochasticMDP:
        """A deterministic model as one outcome of probability 1 per available ``(s, a)``."""
        s, a = np.nonzero(mdp.valid)
        dst = mdp.next_state[s, a]
        return cls(
            name=mdp.name, kind=mdp.kind,
            sa_ptr=np.concatenate([[0], np.cumsum(mdp.valid.reshape(-1))]).astype(np.int64),
            dst=dst.astype(np.int64), prob=np.ones(len(dst)),
            rewards={t: np.asarray(r[s, a], dtype=np.float64) for t, r in mdp.rewards.items()},
            start=mdp.start, goals=mdp.goals, horizon=mdp.horizon,
            action_names=mdp.action_names, params=mdp.params)


EnvModel = TabularMDP | StochasticMDP
"""An env's full model: deterministic, or with several outcomes per ``(s, a)``."""
