"""DQN (deep RL) on any :class:`~app.core.mdp.TabularMDP`, through stable-baselines3.

Needs the extra ``deep`` (``pip install -e ".[deep]"``: ``torch==2.13.0``, a CPU build,
``stable-baselines3``, ``gymnasium``); nothing else in qstore imports this module eagerly.

**The env** is :class:`app.rl.gym_env.TabularEnv`, the one Gymnasium env over a
:class:`~app.core.mdp.TabularMDP` (its docstring: observations, unavailable actions, reward
scaling).

**A trained DQN as a model** (:func:`dqn_edges`): its Q-network is evaluated on every state,
and every available ``(s, a)`` of the env becomes an edge ``(s, a, next_state, q, reward,
visits)`` with the env's own reward (exactly the reward the agent observed there: the MDP is
deterministic) and the number of transitions of the replay buffer from ``s`` taking ``a``
(0 where training never took it). ``edges="visited"`` keeps only the pairs the buffer holds,
as a tabular model's edges are. The default buffer holds every transition of training
(``buffer_size`` = ``total_timesteps``), so the visit counts are those of the whole run.

**Seeding.** ``seed`` seeds Python, numpy and torch (``set_random_seed``), the env and its
action space; training runs on the CPU with ``torch_threads`` threads (default 1). On one
machine the same config trains the same network, bit for bit (the tests check it).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import set_random_seed
from tqdm import tqdm

from app.core.mdp import FloatArray, IntArray, TabularMDP
from app.rl.evaluate import Rollout, greedy_rollout
from app.rl.gym_env import OBSERVATIONS, Observation, TabularEnv, state_embedding
from app.rl.recorder import EdgeBatch

EdgeSet = Literal["available", "visited"]


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters (cleanrl style: one line each). With the defaults a network learns each
    task of the 4×4–8×8 grids and of query-7 in 10 000 steps, 4–8 s on one CPU core (the
    greedy policy reaches the task's optimum; ``qstore reproduce`` records the curves)."""

    total_timesteps: int = 10_000
    """Environment steps of training."""
    learning_rate: float = 1e-3
    """Adam's step size."""
    buffer_size: int | None = None
    """Replay buffer capacity; ``None``: ``total_timesteps`` (keeps every transition)."""
    learning_starts: int = 500
    """Steps of uniformly random actions before the first gradient step (the paper's code:
    50 000 with 1 000 steps in all, so its networks never updated)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    gamma: float = 0.99
    """Discount of the TD target."""
    train_freq: int = 4
    """Environment steps between gradient updates."""
    gradient_steps: int = 1
    """Gradient steps per update."""
    target_update_interval: int = 250
    """Environment steps between copies of the online network into the target network."""
    tau: float = 1.0
    """Soft-update coefficient of the target network (1: a hard copy)."""
    exploration_fraction: float = 0.3
    """Fraction of training over which ε falls linearly..."""
    exploration_initial_eps: float = 1.0
    """...from this..."""
    exploration_final_eps: float = 0.05
    """...to this, then stays."""
    max_grad_norm: float = 10.0
    """Gradient clipping (L2 norm)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the Q-network (ReLU)."""
    observation: Observation = "onehot"
    """``onehot`` or ``embedding`` (see the module docstring)."""
    reward_scale: float | None = None
    """Training rewards are the env's times this; ``None``: 1 / max |reward| of the task."""
    invalid_reward: float = -0.1
    """Reward of an unavailable action (a no-op), in training units (after ``reward_scale``)."""
    eval_every: int = 500
    """Steps between evaluations of the greedy policy for the learning curve (0: none)."""
    torch_threads: int = 1
    """torch CPU threads while training (small networks are fastest on one)."""
    seed: int = 0
    """Seeds Python, numpy, torch, the env and its action space."""

    def __post_init__(self) -> None:
        if self.total_timesteps < 1:
            raise ValueError("total_timesteps must be ≥ 1")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError("gamma must be in [0, 1]")
        if self.learning_rate <= 0:
            raise ValueError("learning_rate must be > 0")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}")
        if self.buffer_size is not None and self.buffer_size < 1:
            raise ValueError("buffer_size must be ≥ 1")
        if self.reward_scale is not None and not self.reward_scale > 0:
            raise ValueError("reward_scale must be > 0")
        if self.torch_threads < 1:
            raise ValueError("torch_threads must be ≥ 1")

    @property
    def buffer(self) -> int:
        return self.total_timesteps if self.buffer_size is None else self.buffer_size


# --- training ------------------------------------------------------------------------------


@dataclass
class LearningCurve:
    """Episode returns over training (env units, without the no-op rewards), and the greedy
    policy's return every ``eval_every`` steps."""

    episode_steps: list[int] = field(default_factory=list)
    episode_returns: list[float] = field(default_factory=list)
    episode_invalid: list[int] = field(default_factory=list)
    episode_epsilon: list[float] = field(default_factory=list)
    eval_steps: list[int] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    eval_reached_goal: list[bool] = field(default_factory=list)

    def rows(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        for i, (t, r, n, e) in enumerate(zip(self.episode_steps, self.episode_returns,
                                             self.episode_invalid, self.episode_epsilon,
                                             strict=True)):
            out.append({"kind": "episode", "timestep": t, "episode": i + 1, "return": r,
                        "invalid_actions": n, "epsilon": e, "reached_goal": None})
        for t, r, g in zip(self.eval_steps, self.eval_returns, self.eval_reached_goal,
                           strict=True):
            out.append({"kind": "greedy", "timestep": t, "episode": None, "return": r,
                        "invalid_actions": None, "epsilon": None, "reached_goal": g})
        return out


@dataclass
class DQNResult:
    """A trained network, the env it trained in, and what training looked like."""

    model: DQN
    env: TabularEnv
    config: DQNConfig
    curve: LearningCurve
    train_seconds: float
    task: str | None = None

    @property
    def mdp(self) -> TabularMDP:
        mdp = self.env.mdp
        assert isinstance(mdp, TabularMDP)  # DQN trains on deterministic envs (make_env)
        return mdp

    def q_table(self) -> FloatArray:
        """``[n_states, n_actions]``: the network's Q on every state, in the env's units."""
        return q_table(self.model, self.env)

    def visits(self) -> tuple[IntArray, int]:
        return buffer_visits(self.model, self.env)

    def rollout(self) -> Rollout:
        """The greedy policy over the available actions from the env's start."""
        return greedy_rollout(self.mdp, self.q_table())


def q_table(model: DQN, env: TabularEnv) -> FloatArray:
    """The Q-network on every state's observation, divided back into the env's units."""
    with torch.no_grad():
        obs, _ = model.policy.obs_to_tensor(env.all_obs())
        q = model.q_net(obs).cpu().numpy().astype(np.float64)
    out: FloatArray = q / env.reward_scale
    return out


def buffer_visits(model: DQN, env: TabularEnv) -> tuple[IntArray, int]:
    """Transitions per available ``(s, a)`` in the replay buffer, and how many transitions
    took an unavailable action (not edges)."""
    buf = model.replay_buffer
    counts = np.zeros(env.valid.shape, dtype=np.int64)
    if buf is None:
        return counts, 0
    size = buf.size()
    states = env.state_ids(buf.observations[:size])
    actions = np.asarray(buf.actions[:size]).reshape(-1).astype(np.int64)
    ok = (actions >= 0) & (actions < env.mdp.n_actions)
    ok[ok] = env.valid[states[ok], actions[ok]]
    np.add.at(counts, (states[ok], actions[ok]), 1)
    return counts, int((~ok).sum())


def dqn_edges(result: DQNResult, edges: EdgeSet = "available") -> EdgeBatch:
    """The model's edges (module docstring): q from the network, the env's reward, the
    replay buffer's visit counts; only available actions, ``visited`` only those it took."""
    mdp = result.mdp
    q = result.q_table()
    visits, _ = result.visits()
    keep = mdp.next_state >= 0
    if edges == "visited":
        keep &= visits > 0
    elif edges != "available":
        raise ValueError("edges must be 'available' or 'visited'")
    s, a = np.nonzero(keep)
    s, a = s.astype(np.int64), a.astype(np.int64)
    return EdgeBatch(src=s, action=a, dst=mdp.next_state[s, a].astype(np.int64),
                     q=q[s, a], reward=result.env.reward[s, a].astype(np.float64),
                     visits=visits[s, a])


Progress = Callable[["DQNResult"], None]
"""Called every ``progress_every`` steps of training with the result so far (its network is
the one being trained: :func:`dqn_edges` of it is a snapshot)."""


class _Monitor(BaseCallback):
    """Collects the learning curve, drives a tqdm bar, and calls ``on_progress``."""

    def __init__(self, result: DQNResult, bar: tqdm[Any] | None,
                 on_progress: Progress | None, every: int) -> None:
        super().__init__()
        self.result = result
        self.bar = bar
        self.on_progress = on_progress
        self.every = every

    def _evaluate(self) -> None:
        rollout = self.result.rollout()
        mdp = self.result.mdp
        ret = float(sum(self.result.env.reward[s, a]
                        for s, a in zip(rollout.states, rollout.actions, strict=False)))
        curve = self.result.curve
        curve.eval_steps.append(self.num_timesteps)
        curve.eval_returns.append(ret)
        curve.eval_reached_goal.append(rollout.reached_goal or not mdp.goals.size)

    def _on_training_start(self) -> None:
        if self.result.config.eval_every:
            self._evaluate()

    def _on_step(self) -> bool:
        curve = self.result.curve
        infos: list[dict[str, Any]] = self.locals.get("infos", [])
        for info in infos:
            if "episode_env_return" in info:
                curve.episode_steps.append(self.num_timesteps)
                curve.episode_returns.append(float(info["episode_env_return"]))
                curve.episode_invalid.append(int(info["episode_invalid"]))
                curve.episode_epsilon.append(float(getattr(self.model, "exploration_rate", 0)))
        every = self.result.config.eval_every
        if every and self.num_timesteps % every == 0:
            self._evaluate()
        if self.bar is not None:
            self.bar.update(1)
            if self.num_timesteps % 500 == 0 and curve.episode_returns:
                tail = curve.episode_returns[-20:]
                self.bar.set_postfix(ret=f"{sum(tail) / len(tail):.4g}",
                                     eps=f"{getattr(self.model, 'exploration_rate', 0):.2f}")
        if self.on_progress is not None and self.num_timesteps % self.every == 0:
            self.on_progress(self.result)
        return True


def make_env(mdp: TabularMDP, reward: FloatArray, config: DQNConfig,
             features: FloatArray | None = None) -> TabularEnv:
    return TabularEnv(mdp, reward, config.observation, config.reward_scale,
                         config.invalid_reward, features)


def train_dqn(
    mdp: TabularMDP,
    reward: FloatArray | str,
    config: DQNConfig | None = None,
    *,
    progress: bool = False,
    desc: str = "dqn",
    position: int = 0,
    on_progress: Progress | None = None,
    progress_every: int = 5_000,
    features: FloatArray | None = None,
) -> DQNResult:
    """Train a DQN on one reward table (or a task's name) of ``mdp``; seeded."""
    config = config or DQNConfig()
    task = reward if isinstance(reward, str) else None
    table = mdp.rewards[reward] if isinstance(reward, str) else reward
    env = make_env(mdp, table, config, features)
    threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    try:
        set_random_seed(config.seed)
        env.reset(seed=config.seed)
        env.action_space.seed(config.seed)
        model = DQN(
            "MlpPolicy", env,
            learning_rate=config.learning_rate,
            buffer_size=config.buffer,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            tau=config.tau,
            gamma=config.gamma,
            train_freq=config.train_freq,
            gradient_steps=config.gradient_steps,
            target_update_interval=config.target_update_interval,
            exploration_fraction=config.exploration_fraction,
            exploration_initial_eps=config.exploration_initial_eps,
            exploration_final_eps=config.exploration_final_eps,
            max_grad_norm=config.max_grad_norm,
            policy_kwargs={"net_arch": list(config.net_arch)},
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
        # SB3's own logger makes a folder tempdir/SB3-<time> at every learn(), even at
        # verbose 0, and writes nothing there; the learning curve is _Monitor's
        model.set_logger(Logger(folder=None, output_formats=[]))
        result = DQNResult(model, env, config, LearningCurve(), 0.0, task)
        bar = tqdm(total=config.total_timesteps, desc=desc, unit="step", position=position,
                   leave=True) if progress else None
        t0 = time.perf_counter()
        try:
            model.learn(total_timesteps=config.total_timesteps,
                        callback=_Monitor(result, bar, on_progress, max(progress_every, 1)))
        finally:
            if bar is not None:
                bar.close()
        result.train_seconds = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)
    return result


# --- evaluation ----------------------------------------------------------------------------


def random_policy_return(mdp: TabularMDP, reward: FloatArray, gamma: float = 1.0) -> float:
    """The expected return of the uniformly random policy over the available actions from the
    start, within the horizon (goals and dead ends end it): exact, by backward induction."""
    valid = mdp.next_state >= 0
    n_avail = valid.sum(axis=1)
    nxt = np.where(valid, mdp.next_state, 0)
    goal = np.zeros(mdp.n_states, dtype=bool)
    goal[mdp.goals] = True
    value = np.zeros(mdp.n_states)
    for _ in range(mdp.horizon):
        q = np.where(valid, reward + gamma * np.where(goal[nxt], 0.0, value[nxt]), 0.0)
        value = np.where(n_avail > 0, q.sum(axis=1) / np.maximum(n_avail, 1), 0.0)
        value[goal] = 0.0
    return float(value[mdp.start])


def rollout_return(mdp: TabularMDP, rollout: Rollout, reward: FloatArray,
                   gamma: float = 1.0) -> float:
    return float(sum(gamma**t * reward[s, a] for t, (s, a)
                     in enumerate(zip(rollout.states, rollout.actions, strict=False))))


def write_curve(curve: LearningCurve, out_dir: str | Path, name: str, title: str = "",
                references: Mapping[str, float] | None = None) -> tuple[Path, Path]:
    """The learning curve as ``<name>.csv`` and ``<name>.png`` (episode returns, their moving
    mean, the greedy policy's return; ``references``: horizontal lines, e.g. the optimum)."""
    from app.plots.charts import new_chart, save_line_chart

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / f"{name}.csv", out / f"{name}.png"
    rows = curve.rows()
    keys = ["kind", "timestep", "episode", "return", "invalid_actions", "epsilon",
            "reached_goal"]
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    fig, ax = new_chart()
    if curve.episode_returns:
        ax.plot(curve.episode_steps, curve.episode_returns, ".", ms=2, alpha=0.3,
                color="tab:blue", label="episode return")
        window = max(1, min(50, len(curve.episode_returns) // 10))
        kernel = np.ones(window) / window
        smooth = np.convolve(curve.episode_returns, kernel, mode="valid")
        ax.plot(curve.episode_steps[window - 1:], smooth, color="tab:blue",
                label=f"moving mean ({window})")
    if curve.eval_returns:
        ax.plot(curve.eval_steps, curve.eval_returns, "o-", ms=3, color="tab:orange",
                label="greedy policy")
    for i, (label, value) in enumerate((references or {}).items()):
        if math.isfinite(value):
            ax.axhline(value, ls="--", lw=1, color=f"C{i + 2}", label=label)
    save_line_chart(fig, ax, png_path, "timestep", "return", title or name)
    return csv_path, png_path


def config_dict(config: DQNConfig) -> dict[str, Any]:
    """The config as JSON-able values (for CSVs and reports)."""
    d = asdict(config)
    d["net_arch"] = "x".join(str(n) for n in config.net_arch)
    return d


__all__ = [
    "OBSERVATIONS",
    "DQNConfig",
    "DQNResult",
    "LearningCurve",
    "TabularEnv",
    "buffer_visits",
    "config_dict",
    "dqn_edges",
    "q_table",
    "random_policy_return",
    "rollout_return",
    "state_embedding",
    "train_dqn",
    "write_curve",
]
