"""ex-zero-discount (paper Algorithm 2): a greedy walk on ``Q_c = Σ w_i Q_i``.

``Q_c`` is formed on every stored (common) edge; from the start the walk takes
``argmax Q_c`` over the out-edges (ties: the lowest action) until it enters a goal, reaches a
state with no stored out-edge, or has taken ``horizon`` steps. On a graph with cycles a
deterministic greedy walk that revisits a state repeats itself forever, so it stops there too
(``stats["stopped"] = "cycle"``): it would never reach a goal.

When it is optimal, and why: a model trained with γ = 0 has ``Q_i(s,a) = (1−(1−α)^η)·r_i(s,a)``
after η visits (paper Lemma 2), which converges to ``r_i(s,a)``; and with a γ = 0 objective only
the first step's reward counts. So once every term's Q has converged on the start's edges, the
first step maximises ``r_c`` over all of them, and if the walk then reaches a goal no path
does better. For any other γ no optimality is claimed: ``Q_i`` then mixes in each term's own
future, and ``Σ w_i Q_i`` is not the composed task's value (paper Lemma 1).
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.core.graph import Graph
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    score_path,
)
from app.solvers.nonzero_discount import count_paths
from app.solvers.spec import ONE_SUCCESSOR, SolverSpec

NAME = "ex-zero-discount"


def _guarantee(graph: Graph, objective: Objective) -> tuple[bool, str]:
    gammas = [m.gamma for m in graph.meta]
    trained_zero = len(gammas) == graph.n_terms and all(g == 0 for g in gammas)
    if trained_zero and objective.gamma == 0:
        return True, (
            "optimal over the stored graph when the walk reaches a goal, once every term's Q "
            "has converged on the start's edges: each model was trained with γ = 0, so its "
            "Q_i(s,a) = (1−(1−α)^η)·r_i(s,a) → r_i(s,a) after η visits (paper Lemma 2), and "
            "with a γ = 0 objective only the first step's reward counts, so the start's "
            "argmax of Σ w_i Q_i is the best first step"
        )
    why = []
    bad = [f"term {i}: γ = {g}" for i, g in enumerate(gammas) if g != 0]
    if bad or len(gammas) != graph.n_terms:
        why.append("models trained with γ ≠ 0 or unknown (" + ", ".join(bad or ["?"]) + ")")
    if objective.gamma != 0:
        why.append(f"objective γ = {objective.gamma}")
    return False, (
        "no optimality claimed: " + "; ".join(why) + ". The greedy walk on Σ w_i Q_i (paper "
        "Algorithm 2) is optimal only for models trained with γ = 0 and a γ = 0 objective, "
        "where Q_i ∝ r_i and only the first step counts; otherwise Q_i carries each term's "
        "own future, not the composed task's"
    )


def ex_zero_discount(
    graph: Graph, objective: Objective, options: SolverOptions | None = None
) -> Solution:
    """The greedy walk on ``Σ w_i Q_i``; raises :class:`NoPathError` only if it cannot take a
    single step from a start that is not a goal."""
    t0 = time.perf_counter()
    weights = np.asarray(objective.weights, dtype=np.float64)
    if weights.shape != (graph.n_terms,):
        raise ValueError(f"expected {graph.n_terms} weights, got {weights.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        qc = weights @ graph.q
    if not np.isfinite(qc).all():
        raise SolverLimitError(
            "the weighted Q-values overflow a float64: scale the weights down", limit="overflow"
        )
    goal = objective.goal_mask(graph)
    indptr, dst = graph.indptr, graph.dst
    s = graph.start
    seen = {s}
    path: list[int] = []
    stopped = "horizon"
    while True:
        if goal[s]:
            stopped = "goal"
            break
        if len(path) >= objective.horizon:
            stopped = "horizon"
            break
        lo, hi = int(indptr[s]), int(indptr[s + 1])
        if lo == hi:
            stopped = "dead-end"
            break
        e = lo + int(np.argmax(qc[lo:hi]))
        path.append(e)
        s = int(dst[e])
        if s in seen and not goal[s]:
            stopped = "cycle"
            break
        seen.add(s)
    if not path and not goal[graph.start]:
        raise NoPathError(
            f"ex-zero-discount cannot take a step from the start ({stopped}): "
            f"{'the horizon is 0' if stopped == 'horizon' else 'it has no stored out-edge'}"
        )
    optimal, guarantee = _guarantee(graph, objective)
    total = count_paths(graph, goal, int(objective.horizon))
    stats: dict[str, float | int | str | bool | None] = {
        "method": "greedy-walk",
        "candidates": 1,
        "paths_total": None if total is None else (int(total) if total < 2**53 else total),
        "pruned_pct": None if not total else 100.0 * (1.0 - 1.0 / total),
        "stopped": stopped,
        "optimal_conditions": optimal,
        "solve_ms": 0.0,
    }
    stats["solve_ms"] = (time.perf_counter() - t0) * 1000.0
    return score_path(graph, path, objective, solver=NAME, guarantee=guarantee, stats=stats,
                      goal=goal)


@with_config(ConfigDict(extra="forbid"))
class ZeroDiscountStats(TypedDict):
    method: str
    candidates: int
    paths_total: int | float | None
    """Start-to-goal paths of the graph (a float past 2^53, ``None`` with cycles)."""
    pruned_pct: float | None
    stopped: str
    """Why the greedy walk ended: ``goal``, ``horizon``, ``dead-end`` or ``cycle``."""
    optimal_conditions: bool
    solve_ms: float


SPEC = SolverSpec(NAME, ex_zero_discount, reads_q=True, needs_env=False, stats=ZeroDiscountStats,
                  reproduce=True,
                  deterministic_only=f"{ONE_SUCCESSOR} (paper Alg. 2: a greedy walk on Σ w_i Q_i "
                                     "follows the one state each action leads to)")
