"""The one Gymnasium env over an env's full model: :class:`TabularEnv`.

One task (a reward table) of a :class:`~app.core.mdp.TabularMDP` or a
:class:`~app.core.mdp.StochasticMDP` as a real ``gymnasium.Env`` with a ``Discrete`` action
space, for stable-baselines3 (``app.rl.dqn``) or any Gymnasium agent. Needs gymnasium (the
extras ``deep`` or ``gym``); the tabular agents (``app.rl.agents``) step the MDP's tables
themselves and need none of it.

- *Dynamics.* A step draws its outcome from ``P(· | s, a)`` with the env's ``np_random``, so
  ``reset(seed=…)`` makes a stochastic env's episodes repeat exactly; a deterministic model is
  the case of one outcome (no draw). The reward is the outcome's, ``r(s, a, s')``: a
  ``[n_states, n_actions]`` table for a ``TabularMDP``, ``[n_out]`` per outcome for a
  ``StochasticMDP`` — or with a last axis of k, a vector of k tasks' rewards a step (as an
  MO-Gymnasium env's: what ``qstore record`` records a built-in env by, one component a task).

- *Observations.* ``onehot`` (default): a ``Discrete(n_states)`` space, which stable-baselines3
  one-hot encodes inside the network, so the replay buffer stores the state id itself.
  ``embedding``: a ``Box`` of a fixed vector per state (:func:`state_embedding`): for Query
  Refinement the TF-IDF (or MiniLM) embedding of the state's query — the same vectors the env
  chose its reviews with — restricted to the dimensions some query uses (lossless: every
  other dimension is 0 for every state); for Grid World ``(row, col) / (W−1)`` plus one bit per
  collected gold. The network then generalizes across similar queries; one-hot learns every
  state separately, which is the tabular setting the paper compares against and what the
  defaults use. Either way a state maps back to its id (observations → state ids), so the
  replay buffer can be counted per ``(s, a)``.
- *Unavailable actions* (``next_state == -1``). DQN in stable-baselines3 has no action mask,
  so an unavailable action is a no-op: the state stays, the step counts toward the horizon,
  and it earns ``invalid_reward`` (in the network's units, see below), with ``info["invalid"]``
  set (no transition of the env: :class:`~app.sdk.recording.RecordEdges` records none). The
  network thus learns that it is worse than staying put would be; nothing of it is ever
  exported: the edges, the greedy policy and every evaluation take the argmax over the
  *available* actions only. Every ``reset`` and ``step`` gives the new state's available
  actions as ``info["action_mask"]`` (Gymnasium's convention, ``int8`` a action). A state with
  no available action that is not a goal (a dead end) ends the episode (``terminated``: nothing
  more can be earned there, so its value is 0).
- *Rewards* are the task's reward table times ``reward_scale`` (default: 1 / the largest
  |reward| of the table, so the network's targets stay within about ±1/(1−γ) whatever the
  task's units — Grid World's +100 at the target would otherwise need thousands of Adam steps
  just to grow the output layer). The exported q is divided back into the env's units.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from app.core.mdp import EnvModel, FloatArray, IntArray, StochasticMDP

Observation = Literal["onehot", "embedding"]
OBSERVATIONS: tuple[Observation, ...] = ("onehot", "embedding")
MAX_ONEHOT_STATES = 65_536
"""A one-hot input layer wider than this is refused: use ``embedding``."""


def state_embedding(mdp: EnvModel, cache_dir: str | Path | None = None) -> FloatArray:
    """``[n_states, d]``: a vector per state (``embedding``, module docstring), as the env's
    kind in the registry (:mod:`app.envs.kinds`) defines it."""
    from app.envs import registry

    features = (registry.get_kind(mdp.kind).state_features(mdp, cache_dir)
                if registry.is_known(mdp.kind) else None)
    if features is None:
        raise ValueError(f"no built-in state embedding for an env of kind {mdp.kind!r}: "
                         "use observation='onehot'")
    return features


class TabularEnv(gym.Env[Any, np.int64]):
    """One task of a :class:`TabularMDP` as a Gymnasium env (module docstring)."""

    def __init__(
        self,
        mdp: EnvModel,
        reward: FloatArray,
        observation: Observation = "onehot",
        reward_scale: float | None = None,
        invalid_reward: float = -0.1,
        features: FloatArray | None = None,
    ) -> None:
        super().__init__()
        if isinstance(mdp, StochasticMDP):
            model, shape = mdp, (mdp.n_outcomes,)
        else:
            model, shape = StochasticMDP.from_tabular(mdp), mdp.next_state.shape
        if reward.shape[:len(shape)] != shape or reward.ndim > len(shape) + 1:
            raise ValueError(f"reward table {reward.shape} does not match the env {shape} "
                             "(or the env's and a last axis of k tasks)")
        self.mdp = mdp
        self.reward = reward
        self.model = model
        """The dynamics as outcomes (a deterministic model's: one per available action)."""
        self._outcome_reward = reward if isinstance(mdp, StochasticMDP) \
            else reward[np.nonzero(model.valid)]
        self.valid = model.valid
        peak = float(np.abs(self._outcome_reward).max(initial=0.0))
        self.reward_scale = (1.0 / peak if peak > 0 else 1.0) if reward_scale is None \
            else float(reward_scale)
        self.invalid_reward = float(invalid_reward)
        self._invalid: Any = self.invalid_reward if reward.ndim == len(shape) \
            else np.full(reward.shape[-1], self.invalid_reward)
        """What an unavailable action earns: a number, or one a task of a vector reward."""
        self.observation = observation
        self._goal = np.zeros(mdp.n_states, dtype=bool)
        self._goal[mdp.goals] = True
        self.action_space = spaces.Discrete(mdp.n_actions)
        self.observation_space: spaces.Space[Any]
        if observation == "onehot":
            if mdp.n_states > MAX_ONEHOT_STATES:
                raise ValueError(f"{mdp.n_states} states is too many for a one-hot input "
                                 f"(at most {MAX_ONEHOT_STATES}): use observation='embedding'")
            self.features = None
            self.observation_space = spaces.Discrete(mdp.n_states)
        elif observation == "embedding":
            feats = state_embedding(mdp) if features is None else features
            if feats.shape[0] != mdp.n_states:
                raise ValueError(f"{feats.shape[0]} embeddings for {mdp.n_states} states")
            self.features = np.ascontiguousarray(feats, dtype=np.float32)
            self._ids = {row.tobytes(): i for i, row in enumerate(self.features)}
            if len(self._ids) != mdp.n_states:
                raise ValueError("two states share an embedding: their observations could not "
                                 "be told apart (use observation='onehot')")
            lo, hi = float(self.features.min()), float(self.features.max())
            self.observation_space = spaces.Box(lo, hi, (self.features.shape[1],), np.float32)
        else:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}")
        self.state = mdp.start
        self.steps = 0
        self.episode_return: Any = 0.0
        self.episode_invalid = 0

    # observations <-> state ids
    def obs(self, state: int) -> Any:
        if self.features is None:
            return np.int64(state)
        return self.features[state]

    def all_obs(self) -> Any:
        """Every state's observation, batched (row i: state i)."""
        if self.features is None:
            return np.arange(self.mdp.n_states, dtype=np.int64)
        return self.features

    def state_ids(self, observations: Any) -> IntArray:
        """State ids of a batch of observations (as a replay buffer stores them)."""
        arr = np.asarray(observations)
        if self.features is None:
            return arr.reshape(-1).astype(np.int64)
        rows = arr.reshape(-1, self.features.shape[1]).astype(np.float32)
        return np.array([self._ids[r.tobytes()] for r in rows], dtype=np.int64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.mdp.start
        self.steps = 0
        self.episode_return = 0.0
        self.episode_invalid = 0
        return self.obs(self.state), {"state": self.state, "action_mask": self.mask(self.state)}

    def mask(self, state: int) -> np.ndarray[Any, np.dtype[np.int8]]:
        """``[n_actions]``: 1 where the action is available at ``state``."""
        mask: np.ndarray[Any, np.dtype[np.int8]] = self.valid[state].astype(np.int8)
        return mask

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        a = int(action)
        s = self.state
        self.steps += 1
        info: dict[str, Any] = {}
        r: Any
        if not 0 <= a < self.mdp.n_actions or not self.valid[s, a]:
            r = self._invalid
            s2 = s
            self.episode_invalid += 1
            info["invalid"] = True
        else:
            where = self.model.outcomes(s, a)
            k = where.start if where.stop - where.start == 1 \
                else self.model.sample(s, a, float(self.np_random.random()))
            s2 = int(self.model.dst[k])
            env_r = self._outcome_reward[k]
            env_r = float(env_r) if np.ndim(env_r) == 0 else env_r.copy()
            self.episode_return = self.episode_return + env_r
            r = self.reward_scale * env_r
        self.state = s2
        terminated = bool(self._goal[s2]) or not self.valid[s2].any()
        truncated = not terminated and self.steps >= self.mdp.horizon
        info["state"] = s2
        info["action_mask"] = self.mask(s2)
        if terminated or truncated:
            info["episode_env_return"] = self.episode_return
            info["episode_invalid"] = self.episode_invalid
            info["reached_goal"] = bool(self._goal[s2])
        return self.obs(s2), r, terminated, truncated, info
