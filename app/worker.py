"""A training worker: train one task on a built-in env, streaming its edges while it learns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from app.client import Client
from app.rl.agents import TabularConfig, train_tabular
from app.rl.mdp import FloatArray, TabularMDP
from app.rl.recorder import EdgeRecorder
from app.schemas import EnvCreate, ModelCreate


@dataclass(frozen=True)
class StreamConfig:
    """How a worker sends what it learns."""

    batch_edges: int = 5_000
    """Send as soon as this many edges changed..."""
    every_episodes: int = 100
    """...or after this many episodes, whichever comes first."""


def env_create(mdp: TabularMDP) -> EnvCreate:
    """The ``POST /envs`` body of a built-in env."""
    return EnvCreate(
        name=mdp.name, n_states=mdp.n_states, n_actions=mdp.n_actions,
        action_names=list(mdp.action_names), start=mdp.start, goals=mdp.goals.tolist(),
        horizon=mdp.horizon, kind=mdp.kind, params=dict(mdp.params),
    )


def train_and_stream(
    client: Client,
    mdp: TabularMDP,
    task: str,
    config: TabularConfig,
    stream: StreamConfig | None = None,
    progress: bool = True,
    position: int = 0,
) -> dict[str, Any]:
    """Register the env (if new) and a model, train, stream the edges, seal; returns the
    sealed model as the server reports it."""
    stream = stream or StreamConfig()
    if task not in mdp.rewards:
        raise ValueError(f"env {mdp.name} has no task {task!r}; it has {', '.join(mdp.tasks)}")
    client.ensure_env(env_create(mdp))
    model = client.create_model(
        mdp.name,
        ModelCreate(task=task, algorithm=config.algorithm, gamma=config.gamma,
                    alpha=config.alpha, episodes=config.episodes, seed=config.seed),
    )
    model_id = int(model["id"])
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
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

    q = train_tabular(mdp, mdp.rewards[task], config, recorder, on_episode)
    flush(q)
    bar.close()
    return client.seal(model_id)
