"""``scratch`` on a stochastic model: Q-learning (or SARSA) on the composed reward from scratch,
then its greedy policy, scored on P̂ like every other solver's.

The simulator is the env's own stochastic model (``SolverOptions.env``, a
:class:`~app.core.mdp.StochasticMDP`) when the env is built in and carries every term's reward —
the paper's OriginalImpl in the real env, each step's outcome drawn from the env's ``P`` —,
else the estimated model P̂ of the graph itself. Its policy is the greedy action of the trained
Q at every state of the graph, among the actions the graph kept there (an action no source
recorded has no value under P̂); its expectations are those of P̂ (:func:`answer`), so they
compare with ``exact``'s, which bounds them.
"""

from __future__ import annotations

import time

import numpy as np

from app.core.graph import FloatArray, IntArray
from app.core.graph_stochastic import StochasticGraph
from app.core.mdp import StochasticMDP
from app.rl.agents import train_tabular
from app.solvers.baselines import MAX_TRAIN_STEPS, SCRATCH_GUARANTEE, training_config
from app.solvers.common import Objective, Solution, SolverLimitError, SolverOptions
from app.solvers.common import composed_rewards as composed
from app.solvers.stochastic import answer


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
    rc = composed(graph, objective)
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
    guarantee = SCRATCH_GUARANTEE.format(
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
