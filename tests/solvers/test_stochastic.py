"""exact on stochastic models against plain value iteration on the same empirical counts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.graph_stochastic import build_stochastic_graph
from app.core.mdp import StochasticMDP
from app.envs.kinds.grid.model import make_grid, slippery
from app.rl import expected
from app.solvers.common import NoPathError, Objective, Policy, SolverOptions
from app.solvers.exact import exact_stochastic, exact_stochastic_many
from app.solvers.gpi import gpi_stochastic
from app.solvers.greedy_k import greedy_k_stochastic
from app.solvers.transfer import transfer_stochastic
from tests.stochastic_mdps import (
    Problem,
    Reference,
    evaluate,
    gpi_policy,
    kept_model,
    random_problem,
    reference,
    source_policy,
)


def action_at(policy: Policy, state: int, k: int) -> int | None:
    """The policy's action at ``(state, k steps left)`` by its rows' rule."""
    default = None
    for s, left, a in zip(policy.states.tolist(), policy.steps_left.tolist(),
                          policy.actions.tolist(), strict=True):
        if s == state and left == k:
            return a
        if s == state and left == -1:
            default = a
    return default


def check(problem: Problem, weights: list[float], gamma: float, horizon: int) -> Reference:
    ref = reference(problem, weights, gamma, horizon)
    graph = build_stochastic_graph(problem.model_edges(), problem.n_actions, problem.start)
    objective = Objective(tuple(weights), np.array(sorted(problem.goals)), horizon, gamma)
    if ref.value == -math.inf:
        with pytest.raises(NoPathError):
            exact_stochastic(graph, objective)
        return ref
    sol = exact_stochastic(graph, objective, SolverOptions(seed=3))
    pol = sol.policy
    assert pol is not None
    tol = 1e-9 * max(1.0, abs(ref.value))
    assert abs(pol.expected_return - ref.value) <= tol
    for got, want in zip(pol.expected_returns, ref.term_values, strict=True):
        assert abs(got - want) <= 1e-9 * max(1.0, abs(want))
    assert abs(pol.goal_probability - ref.goal_probability) <= 1e-9
    # every (state, steps left) the policy reaches has the reference's action, and a row
    assert {(s, k) for s, k in ref.reached} == {
        (s, k) for s, k in ref.reached if action_at(pol, s, k) is not None}
    for s, k in ref.reached:
        assert action_at(pol, s, k) == ref.policy[s, k], (s, k)
    assert set(pol.states.tolist()) == {s for s, _ in ref.reached}
    used = {(s, ref.policy[s, k]) for s, k in ref.reached}
    assert pol.min_visits == (min(ref.visits[u] for u in used) if used else None)
    # the rollout is a trajectory of the policy over recorded outcomes
    states, actions = sol.states.tolist(), sol.actions.tolist()
    assert states[0] == problem.start and len(actions) <= horizon
    for t, (s, a, d) in enumerate(zip(states, actions, states[1:], strict=False)):
        assert a == ref.policy[s, horizon - t] and d in ref.p[s, a]
    assert sol.reached_goal == (states[-1] in problem.goals)
    return ref


@pytest.mark.parametrize("seed", range(40))
@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_exact_equals_plain_value_iteration(seed: int, gamma: float) -> None:
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n_states=int(rng.integers(2, 8)),
                             n_actions=int(rng.integers(1, 4)), terms=int(rng.integers(1, 4)),
                             dag=seed % 4 == 0)
    weights = [float(w) for w in rng.uniform(-2.0, 2.0, size=len(problem.counts))]
    for horizon in (1, 3, 12, 200):  # binding, and long enough for γ = 0.9 to converge
        check(problem, weights, gamma, horizon)


def test_converged_policy_is_stationary_and_a_dag_is_one_pass() -> None:
    # a chain 0 → 1 → 2 (goal) that slips back to 0: γ < 1 values converge in floats
    counts = {(0, 0): {1: 3, 0: 1}, (1, 0): {2: 2, 0: 2}, (1, 1): {1: 1}}
    rewards = {(0, 0, 1): 1.0, (0, 0, 0): 0.0, (1, 0, 2): 5.0, (1, 0, 0): -1.0,
               (1, 1, 1): 0.5}
    p = Problem(2, (0, 1, 2), (counts,), (rewards,), 0, (2,))
    ref = check(p, [1.0], 0.5, 5000)
    sol = exact_stochastic(build_stochastic_graph(p.model_edges(), 2, 0),
                           Objective((1.0,), np.array([2]), 5000, 0.5))
    assert sol.policy is not None and (sol.policy.steps_left == -1).all()
    assert sol.stats["method"] == "backward-induction"
    assert int(sol.stats["steps_left_rows"]) < 5000
    assert ref.goal_probability > 0.99
    dag = Problem(2, (0, 1, 2), ({(0, 0): {1: 1, 2: 3}, (1, 0): {2: 1}},),
                  ({(0, 0, 1): 1.0, (0, 0, 2): 2.0, (1, 0, 2): 3.0},), 0, (2,))
    sol = exact_stochastic(build_stochastic_graph(dag.model_edges(), 2, 0),
                           Objective((1.0,), np.array([2]), 3, 1.0))
    assert sol.stats["method"] == "dag"
    assert sol.policy is not None
    assert sol.policy.expected_return == pytest.approx(0.25 * (1 + 3) + 0.75 * 2)


def test_binding_horizon_emits_steps_left() -> None:
    # at 0: action 0 is a sure 1 now; action 1 pays 0 now and 10 a step later — worth it
    # only with two steps left
    counts = {(0, 0): {2: 1}, (0, 1): {1: 1}, (1, 0): {2: 1}}
    rewards = {(0, 0, 2): 1.0, (0, 1, 1): 0.0, (1, 0, 2): 10.0}
    p = Problem(2, (0, 1, 2), (counts,), (rewards,), 0, (2,))
    graph = build_stochastic_graph(p.model_edges(), 2, 0)
    for h, action in ((1, 0), (2, 1)):
        sol = exact_stochastic(graph, Objective((1.0,), np.array([2]), h, 1.0))
        assert sol.policy is not None
        assert action_at(sol.policy, 0, h) == action


def test_open_successor_is_never_entered_while_steps_remain() -> None:
    # action 1 at 0 pays more, but may land in 3, where nothing was recorded
    counts = {(0, 0): {2: 1}, (0, 1): {2: 5, 3: 1}}
    rewards = {(0, 0, 2): 1.0, (0, 1, 2): 9.0, (0, 1, 3): 9.0}
    p = Problem(2, (0, 2, 3), (counts,), (rewards,), 0, (2,))
    graph = build_stochastic_graph(p.model_edges(), 2, 0)
    sol = exact_stochastic(graph, Objective((1.0,), np.array([2]), 5, 1.0))
    assert sol.policy is not None and sol.policy.actions.tolist() == [0]
    # on the last step an open successor costs nothing: the episode ends there anyway
    sol = exact_stochastic(graph, Objective((1.0,), np.array([2]), 1, 1.0))
    assert sol.policy is not None and sol.policy.actions.tolist() == [1]
    only = Problem(2, (0, 2, 3), ({(0, 1): {2: 5, 3: 1}},), (rewards,), 0, (2,))
    with pytest.raises(NoPathError):
        exact_stochastic(build_stochastic_graph(only.model_edges(), 2, 0),
                         Objective((1.0,), np.array([2]), 5, 1.0))


def test_rollout_is_seeded() -> None:
    counts = {(0, 0): {0: 1, 1: 1}, (1, 0): {0: 1, 2: 1}}
    rewards = {(0, 0, 0): 0.0, (0, 0, 1): 1.0, (1, 0, 0): 0.0, (1, 0, 2): 1.0}
    problem = Problem(1, (0, 1, 2), (counts,), (rewards,), 0, (2,))
    graph = build_stochastic_graph(problem.model_edges(), 1, problem.start)
    objective = Objective((1.0,), np.array([2]), 50, 0.9)
    paths = {seed: [exact_stochastic(graph, objective, SolverOptions(seed=seed)).states.tolist()
                    for _ in range(2)] for seed in range(6)}
    assert all(a == b for a, b in paths.values())
    assert len({tuple(a) for a, _ in paths.values()}) > 1
    # each (s, a) has two successors, each seen once: n(s, a) = 2
    guarantee = exact_stochastic(graph, objective, SolverOptions()).guarantee
    assert guarantee.endswith("its least-visited (s, a) was recorded 2 times")
    one = Problem(1, (0, 1), ({(0, 0): {1: 1}},), ({(0, 0, 1): 1.0},), 0, (1,))
    graph = build_stochastic_graph(one.model_edges(), 1, one.start)
    guarantee = exact_stochastic(graph, Objective((1.0,), np.array([1]), 5, 1.0),
                                 SolverOptions()).guarantee
    assert guarantee.endswith("was recorded 1 time")


def test_batch_equals_single() -> None:
    rng = np.random.default_rng(11)
    problem = random_problem(rng, terms=2)
    graph = build_stochastic_graph(problem.model_edges(), 3, problem.start)
    objective = Objective((0.0, 0.0), np.array(sorted(problem.goals)), 20, 0.95)
    weights = rng.uniform(-1, 1, size=(5, 2))
    try:
        many = exact_stochastic_many(graph, weights, objective)
    except NoPathError:
        pytest.skip("no policy on this draw")
    for row, sol in zip(weights, many, strict=True):
        one = exact_stochastic(graph, Objective(tuple(row.tolist()), objective.goals, 20, 0.95))
        assert sol.policy is not None and one.policy is not None
        assert sol.policy.expected_return == one.policy.expected_return
        assert sol.policy.expected_returns == one.policy.expected_returns
        assert np.array_equal(sol.policy.actions, one.policy.actions)
        assert np.array_equal(sol.states, one.states)


@pytest.mark.parametrize("seed", range(30))
@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_transfer_gpi_greedy_k_equal_plain_policy_evaluation(seed: int, gamma: float) -> None:
    rng = np.random.default_rng(100 + seed)
    problem = random_problem(rng, n_states=int(rng.integers(2, 8)),
                             n_actions=int(rng.integers(1, 4)), terms=int(rng.integers(1, 4)),
                             dag=seed % 3 == 0)
    m = len(problem.counts)
    weights = [float(w) for w in rng.uniform(-2.0, 2.0, size=m)]
    graph = build_stochastic_graph(problem.model_edges(), problem.n_actions, problem.start)
    p, _ = kept_model(problem)
    for horizon in (2, 9, 60):
        objective = Objective(tuple(weights), np.array(sorted(problem.goals)), horizon, gamma)
        sources = [source_policy(problem, p, i, horizon) for i in range(m)]
        values = [evaluate(problem, src, weights, gamma, horizon, p) for src in sources]
        tol = 1e-9 * max([1.0] + [abs(v) for v in values if v > -math.inf])
        if max(values) == -math.inf:
            with pytest.raises(NoPathError):
                transfer_stochastic(graph, objective)
        else:
            sol = transfer_stochastic(graph, objective)
            assert sol.policy is not None
            assert abs(sol.policy.expected_return - max(values)) <= tol
            assert sol.stats["source_term"] == values.index(max(values))
        want = evaluate(problem, gpi_policy(problem, p, sources, weights, gamma, horizon),
                        weights, gamma, horizon, p)
        if want == -math.inf:
            with pytest.raises(NoPathError):
                gpi_stochastic(graph, objective)
        else:
            sol = gpi_stochastic(graph, objective)
            assert sol.policy is not None
            assert abs(sol.policy.expected_return - want) <= tol
            assert all(sol.policy.expected_return >= v - tol for v in values)
        best = reference(problem, weights, gamma, horizon).value
        if best > -math.inf:
            full = greedy_k_stochastic(graph, objective, SolverOptions(k=problem.n_actions))
            assert full.policy is not None
            assert abs(full.policy.expected_return - best) <= 1e-9 * max(1.0, abs(best))
            try:
                one = greedy_k_stochastic(graph, objective, SolverOptions(k=1))
            except NoPathError:
                continue
            assert one.policy is not None and one.policy.expected_return <= best + 1e-9


def recorded(mdp: StochasticMDP, tasks: list[str], rng: np.random.Generator | None,
             episodes: int) -> Problem:
    """Each task a model of ``mdp`` with counts n(s, a, s'): ``episodes`` draws of each
    (s, a) under P (a successor never drawn is not recorded), or, without ``rng``, P scaled
    to integer counts exactly."""
    counts: list[dict] = []
    rewards: list[dict] = []
    for task in tasks:
        c, r = {}, {}
        for s in range(mdp.n_states):
            for a in range(mdp.n_actions):
                out = mdp.outcomes(s, a)
                if out.stop == out.start:
                    continue
                p = mdp.prob[out]
                n = (rng.multinomial(episodes, p / p.sum()) if rng is not None
                     else np.rint(p * episodes).astype(np.int64))
                seen = {int(d): int(k) for d, k in zip(mdp.dst[out], n, strict=True) if k}
                c[s, a] = seen
                for o in range(out.start, out.stop):
                    r[s, a, int(mdp.dst[o])] = float(mdp.rewards[task][o])
        counts.append(c)
        rewards.append(r)
    return Problem(mdp.n_actions, tuple(range(mdp.n_states)), tuple(counts), tuple(rewards),
                   mdp.start, tuple(int(g) for g in mdp.goals))


@pytest.mark.parametrize("gamma", [1.0, 0.9])
@pytest.mark.parametrize("horizon", [6, 40])
def test_slippery_grid_from_sampled_counts_equals_plain_value_iteration(
        gamma: float, horizon: int) -> None:
    mdp = slippery(make_grid(4, moves=4), 0.2)
    for episodes in (3, 30):
        problem = recorded(mdp, ["path", "gold"], np.random.default_rng(episodes), episodes)
        check(problem, [1.0, 0.5], gamma, horizon)


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_counts_proportional_to_p_give_the_true_optimum(gamma: float) -> None:
    mdp = slippery(make_grid(4, moves=4), 0.2)
    problem = recorded(mdp, ["path", "gold"], None, 10)  # P̂ = P: 0.8 / 0.1 / 0.1 → 8 / 1 / 1
    graph = build_stochastic_graph(problem.model_edges(), mdp.n_actions, mdp.start)
    objective = Objective((1.0, 0.5), mdp.goals, 30, gamma)
    sol = exact_stochastic(graph, objective)
    assert sol.policy is not None
    reward = mdp.rewards["path"] + 0.5 * mdp.rewards["gold"]
    plan = expected.optimal(mdp, reward, horizon=30, gamma=gamma)
    best = float(plan.values[30, mdp.start])
    assert abs(sol.policy.expected_return - best) <= 1e-9 * max(1.0, abs(best))
    rows = [{"state": s, "steps_left": None if k < 0 else k, "action": a}
            for s, k, a in zip(sol.policy.states.tolist(), sol.policy.steps_left.tolist(),
                               sol.policy.actions.tolist(), strict=True)]
    table = expected.policy_table(rows, mdp.n_states, 30)
    assert abs(expected.policy_value(mdp, reward, table, 30, gamma) - best) <= 1e-9 * max(
        1.0, abs(best))


def test_stochastic_pareto_refuses_past_its_policy_cap() -> None:
    from app.solvers.common import SolverLimitError
    from app.solvers.fronts.stochastic_pareto import stochastic_pareto_front

    problem = random_problem(np.random.default_rng(3), n_states=7, n_actions=3, terms=2)
    graph = build_stochastic_graph(problem.model_edges(), 3, problem.start)
    objective = Objective((1.0, 1.0), np.array(sorted(problem.goals)), 8, 1.0)
    with pytest.raises(SolverLimitError, match="deterministic stationary") as exc:
        stochastic_pareto_front(graph, objective, None, max_points=100, max_policies=1)
    assert exc.value.limit == "stochastic_policies"
