"""An env's known model as the edges of a stochastic model: composing on its true dynamics.

An env whose model the registry builds (FrozenLake's ``P``, a grid with ``slip``) can be
composed on that model rather than on counts someone recorded. The stochastic graph reads
``P̂(s' | s, a) = n(s, a, s') / n(s, a)``, so each probability becomes an integer count: the
outcomes of one ``(s, a)`` are written over their least common denominator (FrozenLake's thirds
as 1, 1, 1; a slip of 0.1 with four moves as 1, 1 and 18), which divides back to the model's
probabilities up to their own float rounding (checked to 1e-12, else refused — a probability
that is no ratio of integers up to ``max_denominator`` has no exact count).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from app.core import graph_kernels as gk
from app.core.graph import ModelEdges, TermMeta
from app.core.mdp import IntArray, StochasticMDP
from app.envs.registry import BuiltEnv

MAX_DENOMINATOR = 1_000_000


def integer_counts(mdp: StochasticMDP, max_denominator: int = MAX_DENOMINATOR) -> IntArray:
    """``[n_out]``: counts ``n(s, a, s')`` with ``n / n(s, a)`` equal to each probability."""
    if mdp.max_successors <= 1:  # a deterministic model: one outcome of probability 1 each
        return np.ones(mdp.n_outcomes, dtype=np.int64)
    counts = np.zeros(mdp.n_outcomes, dtype=np.int64)
    ptr = mdp.sa_ptr.tolist()
    for i in range(len(ptr) - 1):
        lo, hi = ptr[i], ptr[i + 1]
        if lo == hi:
            continue
        fractions = [Fraction(float(p)).limit_denominator(max_denominator)
                     for p in mdp.prob[lo:hi]]
        scale = math.lcm(*(f.denominator for f in fractions))
        n = np.array([f.numerator * (scale // f.denominator) for f in fractions],
                     dtype=np.int64)
        if not np.allclose(n / n.sum(), mdp.prob[lo:hi], rtol=0.0, atol=1e-12):
            s, a = divmod(i, mdp.n_actions)
            raise ValueError(f"state {s}, action {a}: its probabilities are no ratios of "
                             f"integers up to {max_denominator}")
        counts[lo:hi] = n
    return counts


def true_edges(built: BuiltEnv, components: Sequence[str] | None = None,
               max_denominator: int = MAX_DENOMINATOR) -> list[ModelEdges]:
    """One stochastic model's edges per reward component (default: every one) of the env's
    own model, sorted by ``(src, action, dst)``, with exact integer counts."""
    mdp = built.outcomes
    names = list(mdp.tasks if components is None else components)
    unknown = [c for c in names if c not in mdp.rewards]
    if unknown:
        raise KeyError(f"the env has no reward {unknown[0]!r}; it has {', '.join(mdp.tasks)}")
    counts = integer_counts(mdp, max_denominator)
    sa = mdp.outcome_sa
    src, action = sa // mdp.n_actions, sa % mdp.n_actions
    q = np.full(mdp.n_outcomes, np.nan)
    return [ModelEdges(src=src, action=action, dst=mdp.dst, q=q, reward=mdp.rewards[c],
                       visits=counts, gamma=1.0,
                       meta=TermMeta(task=c, algorithm="external", component=c),
                       stochastic=built.stochastic)
            for c in names]


@dataclass(frozen=True)
class Shape:
    """What the graph of an env's own model from a start will be, known before it is built:
    what a request's caps are checked against (the build of a large env's graph takes
    seconds; this, one compiled pass over its transitions)."""

    states: int
    """States the start reaches (the graph's ``n_states``)."""
    edges: int
    """Outcomes out of them (the graph's ``n_edges``)."""
    max_depth: int | None
    """The longest path from the start; ``None`` when a cycle is reached."""


def reached_shape(built: BuiltEnv, start: int) -> Shape:
    """The shape of ``true_edges(built)``'s graph from ``start``: the same edges, reached the
    same way (every outcome of every action; a goal has none)."""
    model = built.model
    if isinstance(model, StochasticMDP):
        indptr = np.ascontiguousarray(model.sa_ptr[::model.n_actions])  # by state, not (s, a)
        dst = np.ascontiguousarray(model.dst, dtype=np.int64)
    else:  # its next states row by row, without the outcomes' copy of every reward
        valid = model.next_state >= 0
        indptr = np.concatenate([[0], np.cumsum(valid.sum(axis=1))]).astype(np.int64)
        dst = np.ascontiguousarray(model.next_state[valid], dtype=np.int64)
    height, acyclic = gk.reached_heights(indptr, dst, start)
    reached = height >= 0 if acyclic else gk.reachable(indptr, dst, start)
    out = np.diff(indptr)[reached]
    return Shape(states=int(reached.sum()), edges=int(out.sum()),
                 max_depth=int(height[start]) if acyclic else None)


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`reached_shape`'s kernels for its int64
    transitions (a graph's build compiles them for its own int32 ones)."""
    indptr, dst = np.array([0, 1, 1], dtype=np.int64), np.array([1], dtype=np.int64)
    gk.reached_heights(indptr, dst, 0)
    gk.reachable(indptr, dst, 0)
