"""A training worker: train one task on a built-in env, streaming its edges while it learns.

Tabular agents (:func:`train_and_stream`) send the edges each episode updated (on a stochastic
env, every outcome taken of each ``(s, a)`` updated, with its count); a DQN
(:func:`train_dqn_and_stream`, extra ``deep``) sends a snapshot of every edge of the network
every ``StreamConfig.every_steps`` steps and at the end (absolute values, so each snapshot
simply overwrites the last).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from app.contract.envs import EnvCreate
from app.contract.models import ModelCreate
from app.core.mdp import EnvModel, FloatArray, StochasticMDP, TabularMDP
from app.rl.agents import TabularConfig, train_tabular
from app.rl.recorder import EdgeBatch, EdgeRecorder, OutcomeRecorder
from app.sdk.client import Client

if TYPE_CHECKING:
    from app.rl.dqn import DQNConfig, DQNResult, EdgeSet


@dataclass(frozen=True)
class StreamConfig:
    """How a worker sends what it learns."""

    batch_edges: int = 5_000
    """Send as soon as this many edges changed..."""
    every_episodes: int = 100
    """...or after this many episodes, whichever comes first."""
    every_steps: int = 5_000
    """DQN: send a snapshot of every edge after this many environment steps."""


def env_create(mdp: EnvModel) -> EnvCreate:
    """The ``POST /envs`` body of a built-in env."""
    return EnvCreate(
        name=mdp.name, n_states=mdp.n_states, n_actions=mdp.n_actions,
        action_names=list(mdp.action_names), start=int(mdp.start), goals=mdp.goals.tolist(),
        horizon=int(mdp.horizon), kind=mdp.kind, params=dict(mdp.params),
        reward_names=list(mdp.tasks),
        dynamics="stochastic" if isinstance(mdp, StochasticMDP) else "deterministic",
    )


def _register(client: Client, mdp: EnvModel, model: ModelCreate) -> int:
    """Register the env (if new) and a new model of one of its tasks; returns its id."""
    if model.task not in mdp.rewards:
        raise ValueError(
            f"env {mdp.name} has no task {model.task!r}; it has {', '.join(mdp.tasks)}")
    client.ensure_env(env_create(mdp))
    return int(client.create_model(mdp.name, model)["id"])


def train_and_stream(
    client: Client,
    mdp: EnvModel,
    task: str,
    config: TabularConfig,
    stream: StreamConfig | None = None,
    progress: bool = True,
    position: int = 0,
) -> dict[str, Any]:
    """Register the env (if new) and a model, train, stream the edges, seal; returns the
    sealed model as the server reports it."""
    stream = stream or StreamConfig()
    model_id = _register(client, mdp, ModelCreate(
        task=task, algorithm=config.algorithm, gamma=config.gamma, alpha=config.alpha,
        episodes=config.episodes, seed=config.seed))
    reward = mdp.rewards[task]
    recorder = (OutcomeRecorder(mdp, reward) if isinstance(mdp, StochasticMDP)
                else EdgeRecorder(mdp.n_states, mdp.n_actions))
    bar = tqdm(total=config.episodes, desc=f"{task} (model {model_id})", unit="ep",
               disable=not progress, position=position, leave=True)
    sent = 0

    def flush(q: FloatArray) -> None:
        nonlocal sent
        batch = recorder.drain(q)
        if len(batch):
            sent += client.post_edges(model_id, batch.to_ndjson())

    def on_episode(episode: int, total: float, q: FloatArray) -> None:
        bar.update(1)
        if recorder.pending >= stream.batch_edges or (episode + 1) % stream.every_episodes == 0:
            flush(q)
            bar.set_postfix(ret=f"{total:.0f}", sent=sent)

    if isinstance(recorder, OutcomeRecorder):
        q = train_tabular(mdp, reward, config, on_episode=on_episode,
                          outcome_counts=recorder.counts)
    else:
        q = train_tabular(mdp, reward, config, recorder, on_episode)
    flush(q)
    bar.close()
    return client.seal(model_id)


def _post_batches(client: Client, model_id: int, batch: EdgeBatch, size: int) -> int:
    return sum(client.post_edges(model_id, part.to_ndjson()) for part in batch.chunks(size))


def train_dqn_and_stream(
    client: Client,
    mdp: TabularMDP,
    task: str,
    config: DQNConfig,
    stream: StreamConfig | None = None,
    progress: bool = True,
    position: int = 0,
    edges: EdgeSet = "available",
    curve_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Register the env (if new) and a model with ``algorithm: "dqn"``, train a DQN
    (:mod:`app.rl.dqn`), stream its edges, seal; returns the sealed model (its ``alpha`` is
    the network's learning rate, ``episodes`` unset: training is counted in steps). With
    ``curve_dir`` the learning curve is written there as ``dqn-<env>-<task>.csv`` and
    ``.png``."""
    from app.rl.dqn import dqn_edges, rollout_return, train_dqn, write_curve

    stream = stream or StreamConfig()
    model_id = _register(client, mdp, ModelCreate(
        task=task, algorithm="dqn", gamma=config.gamma,
        alpha=config.learning_rate if config.learning_rate <= 1.0 else None, seed=config.seed))

    def snapshot(result: DQNResult) -> None:
        _post_batches(client, model_id, dqn_edges(result, edges), stream.batch_edges)

    result = train_dqn(mdp, task, config, progress=progress, position=position,
                       desc=f"{task} dqn (model {model_id})", on_progress=snapshot,
                       progress_every=stream.every_steps)
    snapshot(result)
    if curve_dir is not None:
        rollout = result.rollout()
        write_curve(result.curve, curve_dir, f"dqn-{mdp.name}-{task}",
                    title=f"DQN on {mdp.name}, task {task} (model {model_id})",
                    references={"final greedy": rollout_return(mdp, rollout, mdp.rewards[task])})
    return client.seal(model_id)
