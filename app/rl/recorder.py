"""The edge recorder (paper Algorithm 1): every Q update becomes an edge of the model's graph.

It keeps, per ``(s, a)``, the destination, the latest observed reward and the visit count, and
marks the pair dirty; :meth:`EdgeRecorder.drain` hands out the dirty edges with their latest
q. Values are absolute (latest q, total visits), so sending a drained batch twice is harmless.
On a stochastic model (:class:`OutcomeRecorder`) an edge is an outcome ``(s, a, s')`` taken,
with its count n(s, a, s').
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from app.core.graph import ModelEdges, TermMeta
from app.core.mdp import FloatArray, IntArray, StochasticMDP


@dataclass(frozen=True)
class EdgeBatch:
    src: IntArray
    action: IntArray
    dst: IntArray
    q: FloatArray
    reward: FloatArray
    visits: IntArray

    def __len__(self) -> int:
        return int(self.src.shape[0])

    def model_edges(self, gamma: float, meta: TermMeta | None = None,
                    stochastic: bool = False) -> ModelEdges:
        """These edges as one model's stored edges, as a build reads them: trained with
        ``gamma``, described by ``meta``."""
        return ModelEdges(self.src, self.action, self.dst, self.q, self.reward, self.visits,
                          gamma, meta or TermMeta(), stochastic=stochastic)

    def chunks(self, size: int) -> Iterator[EdgeBatch]:
        """Consecutive pieces of at most ``size`` edges (the requests a worker sends)."""
        step = max(size, 1)
        for lo in range(0, len(self), step):
            hi = lo + step
            yield EdgeBatch(self.src[lo:hi], self.action[lo:hi], self.dst[lo:hi],
                            self.q[lo:hi], self.reward[lo:hi], self.visits[lo:hi])

    def to_ndjson(self) -> bytes:
        """The wire format of ``POST /models/{id}/edges``: one JSON object a line.

        Formatted directly (``repr`` of a float is JSON's shortest round-trip form): this is
        the worker's hot path, and ``json.dumps`` per edge would triple its cost.
        """
        return "".join(
            f'{{"src":{s},"action":{a},"dst":{d},"q":{q!r},"reward":{r!r},"visits":{v}}}\n'
            for s, a, d, q, r, v in zip(
                self.src.tolist(), self.action.tolist(), self.dst.tolist(),
                self.q.tolist(), self.reward.tolist(), self.visits.tolist(), strict=True,
            )
        ).encode()


class EdgeRecorder:
    def __init__(self, n_states: int, n_actions: int) -> None:
        shape = (n_states, n_actions)
        self.dst = np.full(shape, -1, dtype=np.int64)
        self.reward = np.zeros(shape, dtype=np.float64)
        self.visits = np.zeros(shape, dtype=np.int64)
        self._dirty = np.zeros(shape, dtype=bool)

    def record(self, s: int, a: int, s2: int, r: float) -> None:
        self.dst[s, a] = s2
        self.reward[s, a] = r
        self.visits[s, a] += 1
        self._dirty[s, a] = True

    @property
    def pending(self) -> int:
        return int(self._dirty.sum())

    @property
    def n_edges(self) -> int:
        return int((self.visits > 0).sum())

    def drain(self, q: FloatArray) -> EdgeBatch:
        """The edges updated since the last drain, with their q from ``q`` now."""
        s, a = np.nonzero(self._dirty)
        self._dirty[s, a] = False
        return self._batch(s, a, q)

    def all_edges(self, q: FloatArray) -> EdgeBatch:
        s, a = np.nonzero(self.visits > 0)
        return self._batch(s, a, q)

    def _batch(self, s: IntArray, a: IntArray, q: FloatArray) -> EdgeBatch:
        s, a = s.astype(np.int64), a.astype(np.int64)
        return EdgeBatch(
            src=s, action=a, dst=self.dst[s, a], q=q[s, a].astype(np.float64),
            reward=self.reward[s, a], visits=self.visits[s, a],
        )


def outcome_edges(mdp: StochasticMDP, reward: FloatArray, counts: IntArray, q: FloatArray,
                  outcomes: IntArray) -> EdgeBatch:
    """Outcomes of ``mdp`` (indices into its ``dst``) as edges: n(s, a, s') from ``counts``,
    the outcome's ``reward``, the q of its ``(s, a)``."""
    sa = mdp.outcome_sa[outcomes]
    s, a = sa // mdp.n_actions, sa % mdp.n_actions
    return EdgeBatch(src=s, action=a, dst=mdp.dst[outcomes], q=q[s, a].astype(np.float64),
                     reward=reward[outcomes].astype(np.float64), visits=counts[outcomes])


class OutcomeRecorder:
    """The edge recorder of a stochastic model: :func:`app.rl.agents.train_tabular` counts the
    outcomes it takes into :attr:`counts` (its ``outcome_counts``)."""

    def __init__(self, mdp: StochasticMDP, reward: FloatArray) -> None:
        self.mdp = mdp
        self.reward = reward
        self.counts = np.zeros(mdp.n_outcomes, dtype=np.int64)
        self._drained = np.zeros(mdp.n_outcomes, dtype=np.int64)

    @property
    def pending(self) -> int:
        return int((self.counts != self._drained).sum())

    def drain(self, q: FloatArray) -> EdgeBatch:
        """Every outcome taken of each ``(s, a)`` taken since the last drain: its q changed,
        and each edge of the pair carries it."""
        sa = self.mdp.outcome_sa
        touched = np.isin(sa, sa[self.counts != self._drained])
        self._drained[:] = self.counts
        return outcome_edges(self.mdp, self.reward, self.counts, q,
                             np.flatnonzero(touched & (self.counts > 0)))

    def all_edges(self, q: FloatArray) -> EdgeBatch:
        return outcome_edges(self.mdp, self.reward, self.counts, q,
                             np.flatnonzero(self.counts > 0))
