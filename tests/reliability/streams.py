"""Seeded training streams, recorded ahead of time, for the reliability tests."""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any

import httpx

from app.core.mdp import TabularMDP
from app.rl.agents import TabularConfig, train_tabular
from app.rl.recorder import EdgeRecorder
from app.sdk.client import Client


def recorded_stream(
    mdp: TabularMDP, task: str, config: TabularConfig, every_episodes: int
) -> tuple[list[bytes], list[tuple[Any, ...]]]:
    """The NDJSON bodies a worker sends while it trains (what changed, every few episodes),
    and the model's final edges as the store orders them."""
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    bodies: list[bytes] = []

    def on_episode(episode: int, total: float, q: Any) -> None:
        if (episode + 1) % every_episodes == 0:
            batch = recorder.drain(q)
            if len(batch):
                bodies.append(batch.to_ndjson())

    q = train_tabular(mdp, mdp.rewards[task], config, recorder, on_episode)
    last = recorder.drain(q)
    if len(last):
        bodies.append(last.to_ndjson())
    final = recorder.all_edges(q)
    return bodies, sorted(zip(final.src.tolist(), final.action.tolist(), final.dst.tolist(),
                              final.q.tolist(), final.reward.tolist(), final.visits.tolist(),
                              strict=True))


def final_edges(mdp: TabularMDP, task: str, config: TabularConfig) -> list[tuple[Any, ...]]:
    """What a worker that trains this seeded config leaves in the store."""
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    q = train_tabular(mdp, mdp.rewards[task], config, recorder)
    final = recorder.all_edges(q)
    return sorted(zip(final.src.tolist(), final.action.tolist(), final.dst.tolist(),
                      final.q.tolist(), final.reward.tolist(), final.visits.tolist(),
                      strict=True))


class StatusLog:
    """Every status code the clients it watches received (retried ones included)."""

    def __init__(self) -> None:
        self.counts: Counter[int] = Counter()
        self._lock = threading.Lock()

    def watch(self, client: Client) -> Client:
        client.http.event_hooks = {"response": [self._record]}
        return client

    def _record(self, response: httpx.Response) -> None:
        with self._lock:
            self.counts[response.status_code] += 1

    @property
    def server_errors(self) -> dict[int, int]:
        """5xx answers other than 503 (a busy store, which the client retries)."""
        return {s: n for s, n in self.counts.items() if s >= 500 and s != 503}

    @property
    def total(self) -> int:
        return sum(self.counts.values())
