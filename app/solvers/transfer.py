"""transfer (the paper's TL, §5.1.2): each source model's greedy policy, scored on the composed
reward; the best source wins, and the solution names it.

A *source policy* ``π_i`` is term i's greedy policy over the stored graph: at each state the
out-edge with the highest stored ``Q_i(s, a)``, ties to the lowest action. Only edges every term
recorded exist in the graph (no composed reward is known elsewhere), so where a model's own
favourite action was left out, its policy takes its best stored one. :mod:`app.solvers.gpi`
improves on the same source policies.

Rollouts on a deterministic graph follow the policy from the start until a goal, a dead end (a
state with no stored out-edge) or ``horizon`` steps. A stationary deterministic policy that
revisits a state is in a loop it never leaves, so its rollout stops there too: it can never
reach a goal. A rollout that does not reach a goal is returned with ``reached_goal = False``
(the paper scores it as a failure); transfer never raises :class:`NoPathError` there.

On a stochastic model (:func:`transfer_stochastic`) a source policy is term i's greedy choice
among the kept ``(s, a)`` at each state, evaluated exactly on the estimated P̂ (policy
evaluation by dynamic programming, :mod:`app.solvers.policy_table`), not by rollouts: an
episode ends at a goal or after ``horizon`` steps, and a policy that enters, with steps left, a
state where it has no kept ``(s, a)`` has no known value (``−∞``). The best expected return
wins.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import TypedDict

from app.core.graph import FloatArray, Graph, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.solvers import policy_table
from app.solvers.common import (
    NoPathError,
    Objective,
    Solution,
    SolverOptions,
    composed_rewards,
    score_path,
)
from app.solvers.greedy_k import greedy_choices
from app.solvers.policy_table import PolicyStats, answer, follow
from app.solvers.spec import SolverSpec

BoolArray = NDArray[np.bool_]

GUARANTEE = (
    "none: the best of the {m} source policies (each term's greedy policy in its own Q over the "
    "stored edges), scored on the composed reward — the paper's transfer-learning baseline"
)


def greedy_policies(graph: Graph) -> IntArray:
    """``[m, n_states]``: the edge each term's greedy policy takes at each local state (the
    highest stored Q of that term, ties to the lowest action), ``-1`` where none leaves."""
    return greedy_choices(graph.indptr, graph.q)


def _rollout(graph: Graph, policy: IntArray, goal: BoolArray, horizon: int) -> list[int]:
    """The edges ``policy`` takes from the start (see the module docstring for the stops)."""
    s, edges = graph.start, []
    seen = {s}
    limit = horizon if graph.max_depth is None else min(horizon, graph.max_depth)
    for _ in range(limit):
        if goal[s] or policy[s] < 0:
            break
        e = int(policy[s])
        s = int(graph.dst[e])
        edges.append(e)
        if s in seen:
            break
        seen.add(s)
    return edges


def source_rollouts(graph: Graph, objective: Objective) -> list[Solution]:
    """Each term's greedy policy rolled out from the start and scored on the composed reward
    (the paper's TL_i, one per source): ``transfer`` picks the best of these."""
    composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    policies = greedy_policies(graph)
    m = graph.n_terms
    return [
        score_path(
            graph, _rollout(graph, policies[i], goal, objective.horizon), objective,
            solver="transfer", guarantee=GUARANTEE.format(m=m), goal=goal,
            stats={"source_term": i},
        )
        for i in range(m)
    ]


def best_source(rollouts: Sequence[Solution]) -> int:
    """A rollout reaching a goal beats one that does not; then the higher return; then the
    lower term index."""
    return max(range(len(rollouts)), key=lambda i: (rollouts[i].reached_goal, rollouts[i].ret,
                                                    -i))


def source_stats(graph: Graph, rollouts: Sequence[Solution], best: int
                  ) -> dict[str, float | int | str | bool | None]:
    meta = graph.meta[best] if best < len(graph.meta) else None
    return {
        "sources": len(rollouts),
        "sources_reaching_goal": sum(r.reached_goal for r in rollouts),
        "source_term": best,
        "source_model": None if meta is None else meta.model_id,
        "source_task": None if meta is None else meta.task,
    }


def transfer(graph: Graph, objective: Objective, options: SolverOptions | None = None
             ) -> Solution:
    """The best source policy on the composed reward; ``stats["source_term"]`` names it."""
    t0 = time.perf_counter()
    rollouts = source_rollouts(graph, objective)
    best = best_source(rollouts)
    stats = {
        **source_stats(graph, rollouts, best),
        "method": "rollout",
        "candidates": len(rollouts),
        "solve_ms": (time.perf_counter() - t0) * 1000.0,
    }
    return replace(rollouts[best], stats=stats)


# --- on a stochastic model ---------------------------------------------------------------

STOCHASTIC_GUARANTEE = (
    "none: the best of the {m} source policies (each term's greedy policy in its own Q over the "
    "recorded (s, a)) by expected composed return over at most {{h}} steps under the estimated "
    "model P̂ (evaluated exactly); its least-visited (s, a) was recorded {{v}}"
)


def source_policies(graph: StochasticGraph) -> IntArray:
    """``[m, n_states]``: each term's greedy choice at each local state, ``-1`` where the
    state has none."""
    return greedy_choices(graph.indptr, graph.q)


def source_returns(graph: StochasticGraph, objective: Objective, rc: FloatArray,
                    goal: BoolArray, sources: IntArray) -> list[float]:
    """Each source policy's expected composed return (``−∞``: unknown)."""
    h, gamma = int(objective.horizon), float(objective.gamma)
    w = np.asarray(objective.weights, dtype=np.float64)
    return [float(follow(graph.indptr, graph.outptr, graph.dst, graph.prob, graph.reward,
                         w, goal, gamma, h, graph.start, sources[i : i + 1], False)[1])
            for i in range(len(sources))]


def _best_known(returns: list[float]) -> int:
    """The source with the highest known expected return (ties: the lowest term)."""
    return max(range(len(returns)), key=lambda i: (returns[i], -i))


def _known_stats(graph: StochasticGraph, returns: list[float], best: int
                  ) -> dict[str, float | int | str | bool | None]:
    meta = graph.meta[best] if best < len(graph.meta) else None
    return {
        "sources": len(returns),
        "sources_known": sum(r > -np.inf for r in returns),
        "source_term": best,
        "source_model": None if meta is None else meta.model_id,
        "source_task": None if meta is None else meta.task,
    }


def _no_source(solver: str, h: int) -> NoPathError:
    return NoPathError(f"{solver}: every source policy enters, within {h} steps, a state "
                       "where no (s, a) every term recorded leaves, so no value is known")


def transfer_stochastic(graph: StochasticGraph, objective: Objective,
                        options: SolverOptions | None = None) -> Solution:
    """The source policy with the best expected return on P̂; ``stats["source_term"]``."""
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    sources = source_policies(graph)
    returns = source_returns(graph, objective, rc, goal, sources)
    best = _best_known(returns)
    if returns[best] == -np.inf:
        raise _no_source("transfer", int(objective.horizon))
    return answer(graph, objective, options, sources[best : best + 1], rc, goal,
                  solver="transfer", guarantee=STOCHASTIC_GUARANTEE.format(m=graph.n_terms),
                  stats={**_known_stats(graph, returns, best), "method": "policy-evaluation",
                         "candidates": len(returns)}, t0=t0)


_STRICT = ConfigDict(extra="forbid")


@with_config(_STRICT)
class TransferStats(TypedDict):
    method: str
    sources: int
    sources_reaching_goal: int
    source_term: int
    source_model: int | None
    source_task: str | None
    candidates: int
    solve_ms: float


@with_config(_STRICT)
class TransferStochasticStats(PolicyStats):
    sources: int
    sources_known: int
    """The source policies whose value under P̂ is known."""
    source_term: int
    source_model: int | None
    source_task: str | None
    candidates: int


SPEC = SolverSpec("transfer", transfer, reads_q=True, needs_env=False, stats=TransferStats,
                  warm_up=policy_table.warm_up, reproduce=True, stochastic=transfer_stochastic,
                  stochastic_stats=TransferStochasticStats)
