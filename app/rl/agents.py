"""Tabular Q-learning and SARSA (paper Eqs. 1–2), seeded, recording every update as an edge.

Q-learning: ``Q(s,a) ← Q(s,a) + α[r + γ max_a' Q(s',a') − Q(s,a)]``.
SARSA:      ``Q(s,a) ← Q(s,a) + α[r + γ Q(s',a') − Q(s,a)]``, ``a'`` the action it takes next.
Nothing is bootstrapped past a goal. Exploration is ε-greedy over the available actions, ε
decaying per episode, greedy ties broken at random (with Q starting at 0, always taking the
first action would make "greedy" mean "right"). On a :class:`~app.core.mdp.StochasticMDP` each
step draws its outcome from ``P(· | s, a)`` with the same seeded generator, and the reward is
the outcome's (``reward`` is then ``[n_out]``).
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.core.mdp import EnvModel, FloatArray, IntArray, StochasticMDP, TabularMDP
from app.rl.recorder import EdgeRecorder

Algorithm = Literal["q-learning", "sarsa"]
ALGORITHMS: tuple[Algorithm, ...] = ("q-learning", "sarsa")


@dataclass(frozen=True)
class TabularConfig:
    """Hyperparameters; the defaults are the paper's code's."""

    algorithm: Algorithm = "q-learning"
    """``q-learning`` (off-policy, Eq. 1) or ``sarsa`` (on-policy, Eq. 2)."""
    alpha: float = 0.1
    """Learning rate α."""
    gamma: float = 0.99
    """Discount γ used in training (the compose objective has its own)."""
    episodes: int = 1000
    """Episodes to train; each ends at a goal or after the env's horizon."""
    epsilon_start: float = 1.0
    """ε of the first episode."""
    epsilon_decay: float = 0.99
    """ε is multiplied by this after every episode..."""
    epsilon_min: float = 0.01
    """...and never drops below this."""
    seed: int = 0
    """Seeds every random choice: the same config on the same env trains the same Q."""

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError("alpha must be in (0, 1]")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError("gamma must be in [0, 1]")
        if self.episodes < 0:
            raise ValueError("episodes must be ≥ 0")


def step(mdp: TabularMDP, reward: FloatArray, state: int, action: int) -> tuple[int, float]:
    """One move in the MDP's tables: the next state and the reward (the action is available:
    the agents choose among those only)."""
    return int(mdp.next_state[state, action]), float(reward[state, action])


EpisodeCallback = Callable[[int, float, FloatArray], None]
"""Called after each episode with its index, its undiscounted return and the Q-table."""


Step = Callable[[int, int], tuple[int, float]]


def _sampler(mdp: StochasticMDP, reward: FloatArray, rng: np.random.Generator,
             counts: IntArray | None) -> Step:
    """One move in a stochastic model: an outcome drawn by its cumulative probability (and
    counted in ``counts``)."""
    if reward.shape != (mdp.n_outcomes,):
        raise ValueError(f"a reward per outcome ({mdp.n_outcomes}) is needed, not "
                         f"{reward.shape}")
    ptr, dst, rew = mdp.sa_ptr.tolist(), mdp.dst.tolist(), reward.tolist()
    cumulative = np.cumsum(mdp.prob)
    before = np.concatenate([[0.0], cumulative])[mdp.sa_ptr[:-1]]  # the sum before each (s, a)
    cum = (cumulative - before[mdp.outcome_sa]).tolist()  # within each (s, a), rising to 1
    n_actions = mdp.n_actions

    def move(state: int, action: int) -> tuple[int, float]:
        i = state * n_actions + action
        lo, hi = ptr[i], ptr[i + 1]
        k = lo if hi - lo == 1 else bisect.bisect_right(cum, rng.random(), lo, hi - 1)
        if counts is not None:
            counts[k] += 1
        return dst[k], rew[k]

    return move


def train_tabular(
    mdp: EnvModel,
    reward: FloatArray,
    config: TabularConfig,
    recorder: EdgeRecorder | None = None,
    on_episode: EpisodeCallback | None = None,
    max_steps: int | None = None,
    outcome_counts: IntArray | None = None,
) -> FloatArray:
    """Train on one reward table; returns the Q-table ``[n_states, n_actions]``. With
    ``max_steps`` training stops after that many env steps (a budget shared with another
    method), even within an episode. The recorder (one successor per ``(s, a)``) takes a
    deterministic model only; on a stochastic one ``outcome_counts`` (``[n_out]``) counts the
    outcomes taken, n(s, a, s')."""
    rng = np.random.default_rng(config.seed)
    q = np.zeros((mdp.n_states, mdp.n_actions), dtype=np.float64)
    goal = np.zeros(mdp.n_states, dtype=bool)
    goal[mdp.goals] = True
    actions_at: dict[int, list[int]] = {}
    valid = mdp.valid
    move: Step
    if isinstance(mdp, StochasticMDP):
        if recorder is not None:
            raise ValueError("the edge recorder keeps one successor per (s, a): record a "
                             "stochastic env with app.sdk.recording.RecordEdges")
        move = _sampler(mdp, reward, rng, outcome_counts)
    else:
        if outcome_counts is not None:
            raise ValueError("outcome counts are a stochastic model's: use the recorder")
        table = mdp

        def move(state: int, action: int) -> tuple[int, float]:
            return step(table, reward, state, action)

    def available(s: int) -> list[int]:
        acts = actions_at.get(s)
        if acts is None:
            acts = np.flatnonzero(valid[s]).tolist()
            actions_at[s] = acts
        return acts

    def choose(s: int, epsilon: float) -> int:
        acts = available(s)
        if len(acts) == 1:
            return acts[0]
        if rng.random() < epsilon:
            return acts[int(rng.integers(len(acts)))]
        row = q[s]
        vals = [row[a] for a in acts]
        top = max(vals)
        best = [a for a, v in zip(acts, vals, strict=True) if v == top]
        return best[0] if len(best) == 1 else best[int(rng.integers(len(best)))]

    sarsa = config.algorithm == "sarsa"
    alpha, gamma = config.alpha, config.gamma
    epsilon = config.epsilon_start
    budget = -1 if max_steps is None else int(max_steps)
    for episode in range(config.episodes):
        s = mdp.start
        if not available(s) or budget == 0:
            break
        a = choose(s, epsilon)
        total = 0.0
        steps = 0
        while True:
            s2, r = move(s, a)
            steps += 1
            budget -= 1
            terminated = bool(goal[s2])
            # an episode ends on entering a goal, or after the horizon's steps
            truncated = not terminated and steps >= mdp.horizon
            total += r
            acts2 = available(s2)
            a2 = choose(s2, epsilon) if acts2 and not terminated else -1
            if terminated or not acts2:
                target = r
            elif sarsa:
                target = r + gamma * q[s2, a2]
            else:
                target = r + gamma * max(q[s2, b] for b in acts2)
            q[s, a] += alpha * (target - q[s, a])
            if recorder is not None:
                recorder.record(s, a, s2, r)
            if terminated or truncated or a2 < 0 or budget == 0:
                break
            s, a = s2, a2
        epsilon = max(config.epsilon_min, epsilon * config.epsilon_decay)
        if on_episode is not None:
            on_episode(episode, total, q)
    return q
