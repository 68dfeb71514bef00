"""scratch (the paper's OriginalImpl): Q-learning or SARSA trained on the composed reward from
scratch with the sources' hyperparameters, then its greedy policy — the ground truth for recall,
and the training time a speed-up is measured against.

On a deterministic graph (:func:`scratch`) the policy is rolled out from the start. On a
stochastic model (:func:`scratch_stochastic`) the simulator is the env's own stochastic model
(``SolverOptions.env``, a :class:`~app.core.mdp.StochasticMDP`) when the env is built in and
carries every term's reward — the paper's OriginalImpl in the real env, each step's outcome
drawn from the env's ``P`` —, else the estimated model P̂ of the graph itself. Its policy is
the greedy action of the trained Q at every state of the graph, among the actions the graph
kept there (an action no source recorded has no value under P̂); its expectations are those
of P̂ (:func:`~app.solvers.policy_table.answer`), so they compare with ``exact``'s, which bounds
them.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from pydantic import ConfigDict, with_config

# pydantic validates only typing_extensions' TypedDict before Python 3.12
from typing_extensions import NotRequired, TypedDict  # noqa: UP035

from app.core.graph import FloatArray, Graph, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.core.mdp import EnvModel, StochasticMDP, TabularMDP
from app.rl.agents import ALGORITHMS, Algorithm, TabularConfig, train_tabular
from app.rl.evaluate import greedy_rollout
from app.solvers import policy_table
from app.solvers.common import (
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    composed_rewards,
    score_path,
)
from app.solvers.policy_table import PolicyStats, answer
from app.solvers.spec import SolverSpec
from app.solvers.work import path_length

BoolArray = NDArray[np.bool_]

MAX_TRAIN_STEPS = 10_000_000
"""Training from scratch: the most environment steps (episodes × episode cap) it may take."""
MAX_SCRATCH_TABLE = 50_000_000
"""Training on the stored graph: the most ``states × actions`` its dense Q-table may have."""

GUARANTEE = (
    "none: {algorithm} trained from scratch on the composed reward ({episodes} episodes, "
    "α = {alpha}, γ = {gamma}, seed {seed}) {where}, then its greedy rollout — the paper's "
    "OriginalImpl, the ground truth for recall"
)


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
    guarantee = GUARANTEE.format(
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


def training(graph: Graph, objective: Objective, options: SolverOptions) -> int:
    """Its work estimate: episodes × steps; in the env's own model when it has one, episodes
    run to its horizon."""
    steps = (path_length(graph, int(objective.horizon)) if options.env is None
             else max(options.env.horizon, 1))
    return max(training_config(graph).episodes, 1) * steps


# --- on a stochastic model ---------------------------------------------------------------


def _env_model(graph: StochasticGraph, env: object) -> StochasticMDP | None:
    """The env's model if it can stand for the graph (its actions, states and every term's
    reward)."""
    if not isinstance(env, StochasticMDP) or env.n_actions != graph.n_actions:
        return None
    if graph.n_states and int(graph.states.max()) >= env.n_states:
        return None
    if any(m.reward_name not in env.rewards for m in graph.meta):
        return None
    return env


def _graph_model(graph: StochasticGraph, rc: FloatArray, goal: np.ndarray, horizon: int
                 ) -> StochasticMDP:
    """P̂ over the graph's local states, with the composed reward (goals absorbing)."""
    choice_src = np.repeat(np.arange(graph.n_states, dtype=np.int64), np.diff(graph.indptr))
    counts = np.diff(graph.outptr)
    src = np.repeat(choice_src, counts)
    keep = ~goal[src]
    return StochasticMDP.from_outcomes(
        name="stored-graph", kind="graph", n_states=graph.n_states,
        action_names=tuple(str(a) for a in range(graph.n_actions)), src=src[keep],
        action=np.repeat(graph.action, counts)[keep], dst=graph.dst[keep],
        prob=graph.prob[keep], rewards={"composed": np.repeat(rc, counts)[keep]},
        start=graph.start,
        goals=np.flatnonzero(goal).astype(np.int64), horizon=horizon)


def _greedy_table(graph: StochasticGraph, q: FloatArray, goal: np.ndarray) -> IntArray:
    """``[1, n]``: at each local state the kept choice whose action has the highest q (ties:
    the lowest action), ``-1`` at goals and where nothing was kept."""
    table = np.full((1, graph.n_states), -1, dtype=np.int64)
    for s in range(graph.n_states):
        lo, hi = int(graph.indptr[s]), int(graph.indptr[s + 1])
        if goal[s] or lo == hi:
            continue
        values = q[s, graph.action[lo:hi]]
        table[0, s] = lo + int(np.argmax(values))
    return table


def scratch_stochastic(graph: StochasticGraph, objective: Objective,
                       options: SolverOptions | None = None) -> Solution:
    """Train on ``Σ w_i r_i`` from scratch (module docstring), then answer its greedy policy."""
    t0 = time.perf_counter()
    options = options or SolverOptions()
    rc = composed_rewards(graph, objective)
    goal = objective.goal_mask(graph)
    config = training_config(graph)
    h = int(objective.horizon)
    env = _env_model(graph, options.env)
    if env is not None:
        goals = objective.goals[(objective.goals >= 0) & (objective.goals < env.n_states)]
        moving = ~np.isin(env.outcome_sa // env.n_actions, goals)
        sa = env.outcome_sa[moving]
        reward = np.zeros(env.n_outcomes)
        for w, meta in zip(objective.weights, graph.meta, strict=True):
            reward += w * env.rewards[str(meta.reward_name)]
        mdp = StochasticMDP.from_outcomes(
            name=env.name, kind=env.kind, n_states=env.n_states, action_names=env.action_names,
            src=sa // env.n_actions, action=sa % env.n_actions, dst=env.dst[moving],
            prob=env.prob[moving], rewards={"composed": reward[moving]},
            start=int(graph.states[graph.start]), goals=np.unique(goals).astype(np.int64),
            horizon=env.horizon)
        where = f"in the env {env.name} (its own P)"
    else:
        mdp = _graph_model(graph, rc, goal, h)
        where = "on the stored graph (P̂ of the edges every term recorded)"
    if max(config.episodes, 1) * mdp.horizon > MAX_TRAIN_STEPS:
        raise SolverLimitError(
            f"training from scratch would take up to {config.episodes} episodes × "
            f"{mdp.horizon} steps, more than {MAX_TRAIN_STEPS}; lower the horizon",
            limit="train-steps")
    t1 = time.perf_counter()

    def on_episode(episode: int, _total: float, _q: FloatArray) -> None:
        options.check_deadline("scratch", f"training, after {episode + 1} of "
                                          f"{config.episodes} episodes")

    q = train_tabular(mdp, mdp.rewards["composed"], config,
                      on_episode=on_episode if options.deadline is not None else None)
    t2 = time.perf_counter()
    local_q = q[graph.states] if env is not None else q
    guarantee = GUARANTEE.format(
        algorithm="SARSA" if config.algorithm == "sarsa" else "Q-learning",
        episodes=config.episodes, alpha=config.alpha, gamma=config.gamma, seed=config.seed,
        where=where).replace("its greedy rollout", "its greedy policy, scored on P̂")
    return answer(graph, objective, options, _greedy_table(graph, local_q, goal), rc, goal,
                  solver="scratch", guarantee=guarantee.replace("{", "{{").replace("}", "}}"),
                  stats={"method": config.algorithm,
                         "simulator": "env" if env is not None else "stored-graph",
                         "algorithm": config.algorithm, "alpha": config.alpha,
                         "train_gamma": config.gamma, "episodes": config.episodes,
                         "seed": config.seed, "train_ms": (t2 - t1) * 1000.0},
                  t0=t0)


_STRICT = ConfigDict(extra="forbid")


class _Training(TypedDict):
    """What its training reports, on either dynamics."""

    simulator: str
    """``env`` (the built-in env's full model: a stochastic env's own P) or ``stored-graph``
    (the common edges; a stochastic model's P̂)."""
    algorithm: str
    alpha: float
    train_gamma: float
    episodes: int
    seed: int | None
    train_ms: float


@with_config(_STRICT)
class ScratchStats(_Training):
    method: str
    off_graph_steps: NotRequired[int]
    solve_ms: float


@with_config(_STRICT)
class ScratchStochasticStats(PolicyStats, _Training):
    """Every answer's on P̂, and its training's."""


# trains in the built-in env (else on the stored graph); reproduce runs it itself as the ground
# truth. Training is numpy; on a stochastic model its policy is answered by compiled kernels
SPEC = SolverSpec("scratch", scratch, reads_q=False, needs_env=True, stats=ScratchStats,
                  warm_up=policy_table.warm_up, work=training, stochastic=scratch_stochastic,
                  stochastic_stats=ScratchStochasticStats)
