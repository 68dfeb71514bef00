"""Solver ``ccs``: any non-negative weight vector answered from the graph's convex coverage set.

The CCS holds, for every ``w ≥ 0``, a return vector ``V`` with ``w·V`` the optimum over the
stored graph, so ``argmax_{V ∈ CCS} w·V`` with its path is ``exact``'s answer (its return, not
necessarily its path among ties) in ``O(|CCS|·m)``. The CCS of a graph is computed once by OLS
(:func:`app.solvers.fronts.convex.convex_front`) and kept beside it: entries are keyed by the graph
object (which the compose cache keys by the models' revisions, so a new revision is a new
graph) and the objective's goals, horizon and γ, and die with the graph. On a cold cache the
first ``ccs`` compose computes the CCS first (``stats.ccs_cached = false``) — it costs what
``POST /front`` with ``kind: "convex"`` costs, which warms the same cache.
"""

from __future__ import annotations

import threading
import time
import weakref
from collections import OrderedDict

import numpy as np

from app.core.graph import FloatArray, Graph
from app.core.graph_stochastic import AnyGraph
from app.solvers.common import Objective, Solution, SolverLimitError, SolverOptions, score_path
from app.solvers.exact import GUARANTEE as EXACT_GUARANTEE
from app.solvers.fronts import convex, pareto
from app.solvers.fronts.convex import convex_front
from app.solvers.fronts.pareto import Front

NAME = "ccs"
GUARANTEE = EXACT_GUARANTEE + " (answered from the graph's convex coverage set, computed by OLS)"

Key = tuple[int, bytes, int, float]


class CcsCache:
    """The CCS of recently used graphs, at most ``max_entries``, dropped with their graph."""

    def __init__(self, max_entries: int = 64) -> None:
        self.max_entries = max_entries
        self._entries: OrderedDict[Key, tuple[weakref.ref[AnyGraph], Front]] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def key(graph: AnyGraph, objective: Objective) -> Key:
        goals = np.asarray(objective.goals, dtype=np.int64)
        return (id(graph), np.unique(goals).tobytes(), int(objective.horizon),
                float(objective.gamma))

    def get(self, graph: AnyGraph, objective: Objective) -> Front | None:
        key = self.key(graph, objective)
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return None
            ref, front = entry
            if ref() is not graph:  # a dead graph whose id was reused
                del self._entries[key]
                return None
            self._entries.move_to_end(key)
            return front

    def put(self, graph: AnyGraph, objective: Objective, front: Front) -> None:
        key = self.key(graph, objective)

        def drop(_ref: weakref.ref[AnyGraph]) -> None:
            with self._lock:
                entry = self._entries.get(key)
                if entry is not None and entry[0] is _ref:
                    del self._entries[key]

        with self._lock:
            self._entries[key] = (weakref.ref(graph, drop), front)
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def __len__(self) -> int:
        return len(self._entries)


CACHE = CcsCache()
"""The process's CCS cache (graphs are per process too)."""


def cached_ccs(
    graph: AnyGraph, objective: Objective, options: SolverOptions | None
) -> tuple[Front, bool]:
    """The graph's CCS for the objective's goals, horizon and γ, and whether it was cached."""
    front = CACHE.get(graph, objective)
    if front is not None:
        return front, True
    opts = options or SolverOptions()
    front = convex_front(graph, objective, options, max_points=opts.max_front_points,
                         max_calls=opts.max_oracle_calls)
    CACHE.put(graph, objective, front)
    return front, False


def _non_negative(weights: FloatArray) -> None:
    bad = np.argwhere(weights < 0)
    if len(bad):
        where = f"weight vector {bad[0][0]}, " if weights.ndim == 2 else ""
        raise SolverLimitError(
            f"{where}term {bad[0][-1]} has a negative weight: the convex coverage set answers "
            "non-negative weights only; use solver 'exact'", limit="negative_weight")


def ccs_many(
    graph: Graph, weights: FloatArray, objective: Objective, options: SolverOptions | None = None
) -> list[Solution]:
    """The best CCS point for every row of ``weights``, each scored as a path."""
    t0 = time.perf_counter()
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    if w.shape[1] != graph.n_terms:
        raise ValueError(f"expected {graph.n_terms} weights, got {w.shape}")
    _non_negative(w)
    front, cached = cached_ccs(graph, objective, options)
    values = np.array([p.returns for p in front.points])
    best = np.argmax(w @ values.T, axis=1)  # ties to the first point
    goal = objective.goal_mask(graph)
    share = (time.perf_counter() - t0) * 1000.0 / max(1, len(w))
    stats: dict[str, float | int | str | bool | None] = {
        "method": "ccs", "ccs_points": len(front.points), "ccs_cached": cached,
        "oracle_calls": int(front.stats.get("oracle_calls") or 0), "solve_ms": share,
    }
    guarantee = GUARANTEE.format(h=int(objective.horizon))
    return [
        score_path(graph, front.points[int(j)].edges,
                   Objective(tuple(row.tolist()), objective.goals, objective.horizon,
                             objective.gamma),
                   solver=NAME, guarantee=guarantee, goal=goal, stats=stats)
        for row, j in zip(w, best, strict=True)
    ]


def warm_up() -> None:
    """Compile (or load from numba's cache) the fronts' kernels: ``POST /front`` and this
    solver's cold cache run them."""
    pareto.warm_up()
    convex.warm_up()


def ccs(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """:func:`ccs_many` of the objective's one weight vector."""
    return ccs_many(graph, np.asarray(objective.weights, dtype=np.float64), objective,
                    options)[0]
