"""The edge recorder (paper Algorithm 1, app/rl/recorder.py) on its own and during training."""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.envs.kinds.grid.model import make_grid
from app.rl import agents as agents_module
from app.rl.agents import TabularConfig, train_tabular
from app.rl.recorder import EdgeBatch, EdgeRecorder

PATH_GOLD = {"path": 1.0, "gold": 1.0}


def batch_rows(batch: EdgeBatch) -> dict[tuple[int, int], tuple[int, float, float, int]]:
    return {
        (s, a): (d, q, r, v)
        for s, a, d, q, r, v in zip(
            batch.src.tolist(), batch.action.tolist(), batch.dst.tolist(), batch.q.tolist(),
            batch.reward.tolist(), batch.visits.tolist(), strict=True,
        )
    }


@pytest.fixture
def counted_steps(monkeypatch):
    """Every (s, a, s', r) the env really stepped through, counted outside the recorder."""
    seen: Counter[tuple[int, int, int, float]] = Counter()

    real_step = agents_module.step

    def counting_step(mdp, reward, state, action):
        out = real_step(mdp, reward, state, action)
        seen[(state, action, out[0], out[1])] += 1
        return out

    monkeypatch.setattr(agents_module, "step", counting_step)
    return seen


@pytest.mark.parametrize("algorithm", ["q-learning", "sarsa"])
@pytest.mark.parametrize("moves", [2, 4])
def test_every_step_is_recorded(counted_steps, algorithm, moves) -> None:
    g = make_grid(4, moves=moves, horizon=30)
    reward = g.composed_reward(PATH_GOLD)
    rec = EdgeRecorder(g.n_states, g.n_actions)
    q = train_tabular(g, reward, TabularConfig(algorithm=algorithm, episodes=80, seed=4),
                      recorder=rec)
    steps = sum(counted_steps.values())
    assert steps > 0
    assert int(rec.visits.sum()) == steps
    per_pair: Counter[tuple[int, int]] = Counter()
    for (s, a, _s2, _r), n in counted_steps.items():
        per_pair[(s, a)] += n
    visited = {tuple(x) for x in np.argwhere(rec.visits > 0).tolist()}
    assert visited == set(per_pair)
    assert rec.n_edges == len(visited)
    for (s, a), n in per_pair.items():
        assert rec.visits[s, a] == n
        # destination and reward are the env's own
        assert rec.dst[s, a] == g.next_state[s, a]
        assert rec.reward[s, a] == reward[s, a]
    # what was never visited has no destination
    assert (rec.dst[rec.visits == 0] == -1).all()
    edges = batch_rows(rec.all_edges(q))
    assert set(edges) == visited
    for (s, a), (d, qv, r, v) in edges.items():
        assert (d, qv, r, v) == (g.next_state[s, a], q[s, a], reward[s, a], rec.visits[s, a])


def test_drain_returns_only_dirty_edges_and_empties_the_set() -> None:
    rec = EdgeRecorder(5, 2)
    q = np.arange(10, dtype=np.float64).reshape(5, 2) / 4
    rec.record(0, 1, 3, 2.5)
    rec.record(2, 0, 4, -1.0)
    rec.record(0, 1, 3, 7.0)  # visited again: latest reward, two visits
    assert rec.pending == 2 and rec.n_edges == 2
    first = rec.drain(q)
    assert len(first) == 2
    assert batch_rows(first) == {(0, 1): (3, q[0, 1], 7.0, 2), (2, 0): (4, q[2, 0], -1.0, 1)}
    assert rec.pending == 0
    assert len(rec.drain(q)) == 0  # nothing new
    rec.record(2, 0, 4, -1.5)
    again = rec.drain(q * 2)
    # only the re-recorded edge, with absolute (not incremental) visits and the q of now
    assert batch_rows(again) == {(2, 0): (4, 2 * q[2, 0], -1.5, 2)}
    assert rec.n_edges == 2
    assert set(batch_rows(rec.all_edges(q))) == {(0, 1), (2, 0)}
    for b in (first, again):
        for arr in (b.src, b.action, b.dst, b.visits):
            assert arr.dtype == np.int64
        assert b.q.dtype == np.float64 and b.reward.dtype == np.float64


def test_drained_batches_replayed_as_upserts_equal_the_final_model() -> None:
    """Streaming as a worker does: drain after every episode, upsert by (src, action).

    Q(s, a) only changes when (s, a) is updated, which marks it dirty, so the upserted
    stream after a final drain holds exactly the final Q table and visit counts."""
    g = make_grid(5)
    reward = g.composed_reward(PATH_GOLD)
    rec = EdgeRecorder(g.n_states, g.n_actions)
    store: dict[tuple[int, int], tuple[int, float, float, int]] = {}
    drained_q_match = []

    def on_episode(_i, _ret, q):
        batch = rec.drain(q)
        drained_q_match.append(np.array_equal(batch.q, q[batch.src, batch.action]))
        store.update(batch_rows(batch))

    q = train_tabular(g, reward, TabularConfig(episodes=120, seed=9), recorder=rec,
                      on_episode=on_episode)
    store.update(batch_rows(rec.drain(q)))
    assert all(drained_q_match) and len(drained_q_match) == 120
    assert store == batch_rows(rec.all_edges(q))
    for (s, a), (_d, qv, _r, _v) in store.items():
        assert qv == q[s, a]
    assert rec.pending == 0


def test_q_in_drained_batch_equals_q_table_after_training() -> None:
    g = make_grid(4, moves=4)
    rec = EdgeRecorder(g.n_states, g.n_actions)
    q = train_tabular(g, g.rewards["gold"], TabularConfig(episodes=60, seed=1), recorder=rec)
    batch = rec.drain(q)
    assert len(batch) == rec.n_edges > 0
    assert np.array_equal(batch.q, q[batch.src, batch.action])
    assert np.array_equal(batch.visits, rec.visits[batch.src, batch.action])


def test_to_ndjson_round_trips() -> None:
    g = make_grid(4)
    rec = EdgeRecorder(g.n_states, g.n_actions)
    q = train_tabular(g, g.composed_reward(PATH_GOLD), TabularConfig(episodes=50), recorder=rec)
    batch = rec.drain(q)
    body = batch.to_ndjson()
    assert isinstance(body, bytes) and body.endswith(b"\n")
    lines = body.decode().splitlines()
    assert len(lines) == len(batch)
    decoded = [json.loads(line) for line in lines]
    assert all(set(d) == {"src", "action", "dst", "q", "reward", "visits"} for d in decoded)
    assert {(d["src"], d["action"]): (d["dst"], d["q"], d["reward"], d["visits"])
            for d in decoded} == batch_rows(batch)
    assert all(isinstance(d[k], int) for d in decoded for k in ("src", "action", "dst", "visits"))


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**9), st.integers(0, 7), st.integers(0, 10**9),
                          finite, finite, st.integers(0, 2**62)), max_size=20))
def test_to_ndjson_round_trips_any_finite_values(rows) -> None:
    cols: list[tuple[Any, ...]] = list(zip(*rows, strict=True)) if rows else [()] * 6
    batch = EdgeBatch(
        src=np.array(cols[0], dtype=np.int64), action=np.array(cols[1], dtype=np.int64),
        dst=np.array(cols[2], dtype=np.int64), q=np.array(cols[3], dtype=np.float64),
        reward=np.array(cols[4], dtype=np.float64), visits=np.array(cols[5], dtype=np.int64),
    )
    decoded = [json.loads(line) for line in batch.to_ndjson().decode().splitlines()]
    assert len(decoded) == len(rows)
    for d, (s, a, dst, q, r, v) in zip(decoded, rows, strict=True):
        assert (d["src"], d["action"], d["dst"], d["visits"]) == (s, a, dst, v)
        # exact float round trip (and the sign of -0.0)
        assert d["q"] == q and np.signbit(d["q"]) == np.signbit(q)
        assert d["reward"] == r and np.signbit(d["reward"]) == np.signbit(r)
