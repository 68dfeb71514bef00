"""The baselines every composer is measured against: transfer, GPI, and training from scratch.

- :func:`transfer` (the paper's TL, §5.1.2): each source model's greedy policy, scored on the
  composed reward; the best source wins, and the solution names it.
- :func:`gpi`: generalized policy improvement (Barreto et al., 2017) over the same source
  policies, each evaluated on the composed reward over the stored graph.
- :func:`scratch` (the paper's OriginalImpl): Q-learning or SARSA trained on the composed
  reward with the sources' hyperparameters, then its greedy rollout — the ground truth for
  recall, and the training time a speed-up is measured against.

A *source policy* ``π_i`` is term i's greedy policy over the stored graph: at each state the
out-edge with the highest stored ``Q_i(s, a)``, ties to the lowest action. Only edges every term
recorded exist in the graph (no composed reward is known elsewhere), so where a model's own
favourite action was left out, its policy takes its best stored one.

Rollouts on a deterministic graph follow the policy from the start until a goal, a dead end (a
state with no stored out-edge) or ``horizon`` steps. A stationary deterministic policy that
revisits a state is in a loop it never leaves, so its rollout stops there too: it can never
reach a goal. A rollout that does not reach a goal is returned with ``reached_goal = False``
(the paper scores it as a failure); none of these baselines raises :class:`NoPathError`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from app.core.graph import FloatArray, Graph, IntArray, _gather
from app.core.graph_stochastic import StochasticGraph
from app.core.mdp import EnvModel, TabularMDP
from app.rl.agents import ALGORITHMS, Algorithm, TabularConfig, train_tabular
from app.rl.evaluate import greedy_rollout
from app.solvers.common import (
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    composed_rewards,
    score_path,
)
from app.solvers.greedy_k import greedy_choices

BoolArray = NDArray[np.bool_]
NEVER = np.iinfo(np.int64).max
"""Steps to a goal of a state whose policy never reaches one."""

MAX_GPI_STEPS = 1_000_000
"""GPI walks its path one step at a time; with cycles and a huge horizon it may loop that long."""
MAX_TRAIN_STEPS = 10_000_000
"""Training from scratch: the most environment steps (episodes × episode cap) it may take."""
MAX_SCRATCH_TABLE = 50_000_000
"""Training on the stored graph: the most ``states × actions`` its dense Q-table may have."""

TRANSFER_GUARANTEE = (
    "none: the best of the {m} source policies (each term's greedy policy in its own Q over the "
    "stored edges), scored on the composed reward — the paper's transfer-learning baseline"
)
GPI_GUARANTEE = (
    "at least as good as every source policy: generalized policy improvement over the {m} "
    "terms' greedy policies, each evaluated on the composed reward over the stored graph, "
    "reaches a goal within {h} steps whenever one of them does, with a return at least that of "
    "each one that does; not optimal in general"
)
SCRATCH_GUARANTEE = (
    "none: {algorithm} trained from scratch on the composed reward ({episodes} episodes, "
    "α = {alpha}, γ = {gamma}, seed {seed}) {where}, then its greedy rollout — the paper's "
    "OriginalImpl, the ground truth for recall"
)


# --- source policies and rollouts -------------------------------------------------------------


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
            solver="transfer", guarantee=TRANSFER_GUARANTEE.format(m=m), goal=goal,
            stats={"source_term": i},
        )
        for i in range(m)
    ]


def _best_source(rollouts: Sequence[Solution]) -> int:
    """A rollout reaching a goal beats one that does not; then the higher return; then the
    lower term index."""
    return max(range(len(rollouts)), key=lambda i: (rollouts[i].reached_goal, rollouts[i].ret,
                                                    -i))


def _source_stats(graph: Graph, rollouts: Sequence[Solution], best: int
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
    best = _best_source(rollouts)
    stats = {
        **_source_stats(graph, rollouts, best),
        "method": "rollout",
        "candidates": len(rollouts),
        "solve_ms": (time.perf_counter() - t0) * 1000.0,
    }
    return replace(rollouts[best], stats=stats)


# --- generalized policy improvement -----------------------------------------------------------


@dataclass(frozen=True)
class PolicyValues:
    """A source policy evaluated on the composed reward over the stored graph."""

    value: FloatArray
    """``[n_states]``: the composed return of following the policy until it enters a goal."""
    steps: IntArray
    """``[n_states]``: how many steps that takes; :data:`NEVER` where it never does."""


def evaluate_policy(graph: Graph, policy: IntArray, rc: FloatArray, goal: BoolArray,
                    gamma: float) -> PolicyValues:
    """Exact evaluation of a deterministic policy: a breadth-first pass back from the goals
    over the policy's own edges, ``V(s) = r_c(s, π(s)) + γ·V(s')``, ``O(|S|)``.

    With at most ``k`` steps left, the policy's value at ``s`` is ``value[s]`` if
    ``steps[s] ≤ k`` and ``−∞`` otherwise: a path must end at a goal within the horizon, so
    a policy that hits a dead end, loops, or needs more steps than are left is worth ``−∞``.
    """
    n = graph.n_states
    value = np.full(n, -np.inf)
    steps = np.full(n, NEVER, dtype=np.int64)
    value[goal], steps[goal] = 0.0, 0
    if graph.n_edges == 0:
        return PolicyValues(value, steps)
    succ = np.where(policy >= 0, graph.dst[np.maximum(policy, 0)], -1)
    succ[goal] = -1  # goals are absorbing
    srcs = np.flatnonzero(succ >= 0)
    order = np.argsort(succ[srcs], kind="stable")
    srcs = srcs[order]
    ptr = np.searchsorted(succ[srcs], np.arange(n + 1)).astype(np.int64)
    frontier = np.flatnonzero(goal)
    while len(frontier):
        # a state has one successor, so it is reached from exactly one frontier, once
        pred = _gather(ptr, srcs, frontier)
        value[pred] = rc[policy[pred]] + gamma * value[succ[pred]]
        steps[pred] = steps[succ[pred]] + 1
        frontier = pred
    return PolicyValues(value, steps)


def gpi(graph: Graph, objective: Objective, options: SolverOptions | None = None) -> Solution:
    """Act by ``argmax_a max_i Q_c^{π_i}(s, a)``, with ``Q_c^{π_i}(s, a) = r_c(s, a) +
    γ·V_c^{π_i}(s')`` and ``V`` counted with the steps left (see :func:`evaluate_policy`).

    By the GPI theorem (here in its finite-horizon form, ``−∞`` for "no goal in time"), the
    resulting policy's value at every state and number of steps left is at least every source
    policy's. GPI scores every action, not only the sources' own, so it can reach a goal where
    no source does from the start (one source may from a successor). Only if no action at the
    start has a finite ``Q`` (no successor from which any source reaches a goal in time) is
    there nothing to improve on: GPI then returns the best source rollout, as
    :func:`transfer` does, with ``stats["fallback"] = "transfer"``.
    """
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    gamma, h = float(objective.gamma), int(objective.horizon)
    policies = greedy_policies(graph)
    m = graph.n_terms
    evaluated = [evaluate_policy(graph, policies[i], rc, goal, gamma) for i in range(m)]
    value = np.vstack([pv.value for pv in evaluated])
    steps = np.vstack([pv.steps for pv in evaluated])

    def best_edge(s: int, left: int) -> tuple[int, int, float]:
        """The edge out of ``s`` and the source whose ``Q`` is the highest with ``left``
        steps left; ``(-1, -1, −∞)`` if no source reaches a goal in time from any successor."""
        e0, e1 = int(graph.indptr[s]), int(graph.indptr[s + 1])
        if e0 == e1:
            return -1, -1, -np.inf
        d = graph.dst[e0:e1]
        # clamped: a horizon past 2^63 must not make NEVER look reachable
        feasible = steps[:, d] <= min(left, NEVER - 1) - 1
        # masked before multiplying: with γ = 0, 0·−∞ would be NaN
        q = np.where(feasible, rc[e0:e1] + gamma * np.where(feasible, value[:, d], 0.0),
                     -np.inf)
        flat = int(np.argmax(q.max(axis=0)))  # ties: the lowest action
        src = int(np.argmax(q[:, flat]))  # ties: the lowest term
        return e0 + flat, src, float(q[src, flat])

    s, edges, used = graph.start, [], []
    limit = h if graph.max_depth is None else min(h, graph.max_depth)
    if not goal[s] and best_edge(s, h)[2] == -np.inf:
        rollouts = source_rollouts(graph, objective)
        best = _best_source(rollouts)
        return replace(
            rollouts[best],
            solver="gpi",
            guarantee=GPI_GUARANTEE.format(m=m, h=h),
            stats={**_source_stats(graph, rollouts, best), "method": "gpi",
                   "fallback": "transfer", "solve_ms": (time.perf_counter() - t0) * 1000.0},
        )
    for t in range(min(limit, MAX_GPI_STEPS)):
        if goal[s]:
            break
        e, src, q = best_edge(s, h - t)
        # by the GPI theorem a finite value at the start stays finite along the walk
        assert e >= 0 and q > -np.inf, "gpi: lost every source policy's way to a goal"
        edges.append(e)
        used.append(src)
        s = int(graph.dst[e])
    else:
        if not goal[s] and limit > MAX_GPI_STEPS:
            raise SolverLimitError(
                f"gpi walked {MAX_GPI_STEPS} steps without reaching a goal on a graph with "
                f"cycles; lower the horizon ({h})", limit="horizon",
            )
    return score_path(
        graph, edges, objective, solver="gpi", guarantee=GPI_GUARANTEE.format(m=m, h=h),
        goal=goal,
        stats={
            "method": "gpi",
            "sources": m,
            "sources_reaching_goal": int((steps[:, graph.start] <= h).sum()),
            "sources_used": len(set(used)),
            "candidates": m,
            "solve_ms": (time.perf_counter() - t0) * 1000.0,
        },
    )


# --- training from scratch --------------------------------------------------------------------


def training_config(graph: Graph | StochasticGraph) -> TabularConfig:
    """The sources' hyperparameters: per field, the first term that has it (in term order),
    else :class:`TabularConfig`'s default. The algorithm is the first term's that is tabular
    (``q-learning`` or ``sarsa``), else Q-learning."""
    default = TabularConfig()
    algorithm: Algorithm = default.algorithm
    for meta in graph.meta:
        if meta.algorithm in ALGORITHMS:
            algorithm = "sarsa" if meta.algorithm == "sarsa" else "q-learning"
            break
    alpha = next((mt.alpha for mt in graph.meta if mt.alpha is not None), default.alpha)
    gamma = next((mt.gamma for mt in graph.meta if mt.gamma is not None), default.gamma)
    episodes = next((mt.episodes for mt in graph.meta if mt.episodes is not None),
                    default.episodes)
    seed = next((mt.seed for mt in graph.meta if mt.seed is not None), default.seed)
    # numpy seeds must be non-negative; a stored seed may be any 64-bit integer
    return TabularConfig(algorithm=algorithm, alpha=alpha, gamma=gamma, episodes=episodes,
                         seed=seed % 2**64)


def graph_mdp(graph: Graph, rc: FloatArray, goal: BoolArray, horizon: int) -> TabularMDP:
    """The stored graph as a simulator, in local state ids: its common edges with their
    composed rewards; actions nobody stored (and every action at a goal) are unavailable."""
    n = graph.n_states
    if n * graph.n_actions > MAX_SCRATCH_TABLE:
        raise SolverLimitError(
            f"training from scratch on the stored graph needs a {n} × {graph.n_actions} "
            f"Q-table, more than {MAX_SCRATCH_TABLE} entries", limit="scratch-table",
        )
    src = graph.src_of(np.arange(graph.n_edges, dtype=np.int64))
    next_state = np.full((n, graph.n_actions), -1, dtype=np.int64)
    reward = np.zeros((n, graph.n_actions), dtype=np.float64)
    next_state[src, graph.action] = graph.dst
    reward[src, graph.action] = rc
    next_state[goal] = -1
    return TabularMDP(
        name="stored-graph", kind="graph", next_state=next_state,
        rewards={"composed": reward}, start=graph.start,
        goals=np.flatnonzero(goal).astype(np.int64), horizon=horizon,
        action_names=tuple(str(a) for a in range(graph.n_actions)),
    )


def _edge_ids(graph: Graph, local_src: IntArray, actions: IntArray) -> IntArray:
    """The graph edge of each ``(local src, action)``, ``-1`` where the graph has none."""
    if graph.n_edges == 0 or len(local_src) == 0:
        return np.full(len(local_src), -1, dtype=np.int64)
    keys = graph.src_of(np.arange(graph.n_edges, dtype=np.int64)) * graph.n_actions + graph.action
    want = local_src * graph.n_actions + actions
    pos = np.minimum(np.searchsorted(keys, want), graph.n_edges - 1)
    found = (local_src >= 0) & (keys[pos] == want)
    return np.where(found, pos, -1).astype(np.int64)


def _env_simulator(graph: Graph, env: EnvModel | None) -> TabularMDP | None:
    """``env`` if it can stand for the graph: deterministic, same actions, the graph's states,
    every term's reward (its component's, else its task's) among the env's rewards."""
    if not isinstance(env, TabularMDP) or env.n_actions != graph.n_actions:
        return None
    if graph.n_states and int(graph.states.max()) >= env.n_states:
        return None
    if any(m.reward_name not in env.rewards for m in graph.meta) \
            or len(graph.meta) != graph.n_terms:
        return None
    return env


def scratch(graph: Graph, objective: Objective, options: SolverOptions | None = None
            ) -> Solution:
    """Train on ``Σ w_i r_i`` from scratch, then follow the greedy policy from the start.

    The simulator: ``options.env`` (the env's full model) when it is given and covers every
    term's task — training then explores the real env, exactly the paper's OriginalImpl, and
    its path may take transitions no source recorded (their ``edges`` are ``-1``; the step
    rewards come from the env's own reward tables), and episodes are capped at the env's
    horizon as the sources' were. Otherwise the stored graph itself is the MDP (only the edges
    every term recorded, with their composed rewards, episodes capped at the objective's
    horizon): then the path lies on the graph and can never beat ``exact``. The greedy rollout
    is capped at the objective's horizon. Deterministic: training is seeded with the sources'
    seed.
    """
    t0 = time.perf_counter()
    rc = composed_rewards(graph, objective)
    goal_local = objective.goal_mask(graph)
    config = training_config(graph)
    h = int(objective.horizon)
    env = _env_simulator(graph, options.env if options is not None else None)
    if env is not None:
        start = int(graph.states[graph.start])
        goals = np.unique(objective.goals[(objective.goals >= 0)
                                          & (objective.goals < env.n_states)])
        mdp = replace(env, start=start, goals=goals.astype(np.int64))
        reward = np.zeros(env.next_state.shape, dtype=np.float64)
        for w, meta in zip(objective.weights, graph.meta, strict=True):
            reward += w * env.rewards[str(meta.reward_name)]
        goal = np.zeros(env.n_states, dtype=bool)
        goal[mdp.goals] = True
        where = f"in the env {env.name}"
    else:
        train_h = h if graph.max_depth is None else min(h, graph.max_depth)
        mdp = graph_mdp(graph, rc, goal_local, train_h)
        reward = np.asarray(mdp.rewards["composed"])
        goal = goal_local
        where = "on the stored graph (its common edges as an MDP)"
    if max(config.episodes, 1) * mdp.horizon > MAX_TRAIN_STEPS:
        raise SolverLimitError(
            f"training from scratch would take up to {config.episodes} episodes × "
            f"{mdp.horizon} steps, more than {MAX_TRAIN_STEPS}; lower the horizon",
            limit="train-steps",
        )
    t1 = time.perf_counter()
    at_goal = bool(goal[mdp.start])
    budget = options or SolverOptions()

    def on_episode(episode: int, _total: float, _q: FloatArray) -> None:
        budget.check_deadline("scratch", f"training, after {episode + 1} of "
                                         f"{config.episodes} episodes")

    q = (np.zeros(mdp.next_state.shape) if at_goal else train_tabular(
        mdp, reward, config, on_episode=on_episode if budget.deadline is not None else None))
    t2 = time.perf_counter()
    rollout = greedy_rollout(mdp, q, horizon=h, goal=goal, stop_on_loop=True)
    states_l, actions_l = rollout.states, rollout.actions
    states, actions = np.asarray(states_l, dtype=np.int64), np.asarray(actions_l, dtype=np.int64)
    stats: dict[str, float | int | str | bool | None] = {
        "method": config.algorithm,
        "simulator": "env" if env is not None else "stored-graph",
        "algorithm": config.algorithm,
        "alpha": config.alpha,
        "train_gamma": config.gamma,
        "episodes": config.episodes,
        "seed": config.seed,
        "train_ms": (t2 - t1) * 1000.0,
    }
    guarantee = SCRATCH_GUARANTEE.format(
        algorithm="SARSA" if config.algorithm == "sarsa" else "Q-learning",
        episodes=config.episodes, alpha=config.alpha, gamma=config.gamma, seed=config.seed,
        where=where,
    )
    if env is None:
        edges = _edge_ids(graph, states[:-1], actions)
        sol = score_path(graph, edges, objective, solver="scratch", guarantee=guarantee,
                         goal=goal_local, stats=stats)
        sol.stats["solve_ms"] = (time.perf_counter() - t0) * 1000.0
        return sol
    edges = _edge_ids(graph, graph.local(states[:-1]), actions)
    src = states[:-1]
    per_term = np.vstack([env.rewards[str(m.reward_name)][src, actions] for m in graph.meta])
    discount = objective.gamma ** np.arange(len(actions), dtype=np.float64)
    step_rewards = reward[src, actions]
    stats["off_graph_steps"] = int((edges < 0).sum())
    stats["solve_ms"] = (time.perf_counter() - t0) * 1000.0
    return Solution(
        edges=edges,
        states=states,
        actions=actions,
        step_rewards=step_rewards,
        ret=float(step_rewards @ discount),
        term_returns=tuple((per_term @ discount).tolist()),
        reached_goal=bool(goal[states[-1]]),
        solver="scratch",
        guarantee=guarantee,
        stats=stats,
    )


__all__ = [
    "NEVER",
    "PolicyValues",
    "evaluate_policy",
    "gpi",
    "graph_mdp",
    "greedy_policies",
    "scratch",
    "source_rollouts",
    "training_config",
    "transfer",
]
