"""ex-zero-discount (app/solvers/zero_discount.py): the greedy walk on Σ w_i Q_i (paper Alg. 2).

Optimal (equal to ``exact``) for models trained with γ = 0 and a γ = 0 objective whenever the
walk reaches a goal; for any other γ its guarantee claims nothing, and a test shows why.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import ModelEdges, TermMeta, build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig, train_tabular
from app.rl.recorder import EdgeRecorder
from app.solvers.common import NoPathError, Objective, SolverLimitError
from app.solvers.exact import exact
from app.solvers.zero_discount import ex_zero_discount
from tests.randgraphs import Problem, problems


def q_equals_r(p: Problem, model_gamma: float = 0.0) -> list[ModelEdges]:
    """The terms of a problem as γ = 0 models whose Q has converged: Q = r exactly."""
    terms = []
    for t in p.model_edges(gamma=model_gamma):
        terms.append(replace(t, q=t.reward.copy(),
                             meta=TermMeta(algorithm="q-learning", gamma=model_gamma,
                                           alpha=0.1, episodes=1000)))
    return terms


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(gammas=st.just(0.0)))
def test_gamma_zero_models_and_objective_match_exact(p: Problem) -> None:
    graph = build_graph(q_equals_r(p), p.n_actions, p.start, p.goal_array())
    objective = Objective(p.weights, p.goal_array(), p.horizon, 0.0)
    try:
        sol = ex_zero_discount(graph, objective)
    except NoPathError:
        assert not objective.goal_mask(graph)[graph.start]
        return
    assert sol.solver == "ex-zero-discount"
    assert sol.stats["optimal_conditions"] is True
    assert sol.guarantee.startswith("optimal over the stored graph when the walk reaches a goal")
    assert len(sol.edges) <= p.horizon
    if not sol.reached_goal:
        assert sol.stats["stopped"] in ("dead-end", "horizon", "cycle")
        return
    want = exact(graph, objective)  # a goal was reached, so a path exists
    assert math.isclose(sol.ret, want.ret, rel_tol=0, abs_tol=1e-9), (sol.ret, want.ret)


@cache
def gamma_zero_grid(tasks: tuple[str, ...], algorithm: str, moves: int):
    mdp = make_grid(5, moves=moves, hazard_seed=3)
    terms = []
    for task in tasks:
        recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
        config = TabularConfig(algorithm=algorithm, gamma=0.0, alpha=0.5, episodes=1000,
                               epsilon_decay=0.998, seed=11)
        q = train_tabular(mdp, mdp.rewards[task], config, recorder)
        b = recorder.all_edges(q)
        meta = TermMeta(task=task, algorithm=algorithm, gamma=0.0, alpha=config.alpha,
                        episodes=config.episodes)
        terms.append(b.model_edges(0.0, meta))
    return mdp, terms


@pytest.mark.parametrize("algorithm", ["q-learning", "sarsa"])
@pytest.mark.parametrize("moves", [2, 4])
@pytest.mark.parametrize(
    ("tasks", "weights"),
    [
        (("path", "gold"), (1.0, 1.0)),
        (("gold", "hazard"), (2.0, 3.0)),
        (("path", "hazard", "step-cost"), (0.5, 1.0, 1.0)),
        (("gold", "hazard"), (1.0, -1.0)),
    ],
)
def test_trained_with_gamma_zero_matches_exact(algorithm, moves, tasks, weights) -> None:
    """Models really trained with γ = 0 (α = 0.5, 1000 episodes), composed from every start
    whose out-edges every term visited ≥ 30 times, so that Q = (1 − 0.5^η)·r ≈ r there."""
    mdp, terms = gamma_zero_grid(tasks, algorithm, moves)
    checked = 0
    for start in range(mdp.n_states):
        if mdp.is_goal(start):
            continue
        graph = build_graph(terms, mdp.n_actions, start, mdp.goals)
        lo, hi = graph.indptr[graph.start], graph.indptr[graph.start + 1]
        if hi == lo or graph.visits[:, lo:hi].min() < 30:
            continue
        # Q_i = (1 − 0.5^η)·r_i: converged on the start's edges
        np.testing.assert_allclose(graph.q[:, lo:hi], graph.reward[:, lo:hi], atol=1e-6)
        objective = Objective(weights, mdp.goals, mdp.horizon, 0.0)
        sol = ex_zero_discount(graph, objective)
        assert sol.stats["optimal_conditions"] is True
        if sol.reached_goal:
            assert sol.ret == pytest.approx(exact(graph, objective).ret, abs=1e-9)
            checked += 1
    assert checked >= 3


def test_not_optimal_with_a_discount_and_says_so() -> None:
    """0 →a0→ 1 pays 1, then 1 → 3 (goal) pays 0; 0 →a1→ 2 pays 0, then 2 → 3 pays 10. Models
    that learned Q = r (myopic) lead the greedy walk to the first step's 1; a γ > 0 objective
    values the other branch at 10 (or 9 with γ = 0.9)."""
    base = {(0, 0): 1, (0, 1): 2, (1, 0): 3, (2, 0): 3}
    r = np.array([1.0, 0.0, 0.0, 10.0])
    for model_gamma, objective_gamma in ((0.9, 1.0), (0.0, 0.9), (0.9, 0.0)):
        edges = ModelEdges(np.array([0, 0, 1, 2]), np.array([0, 1, 0, 0]),
                           np.array([base[k] for k in sorted(base)]), r.copy(), r.copy(),
                           np.ones(4, np.int64), model_gamma,
                           TermMeta(algorithm="q-learning", gamma=model_gamma, alpha=0.1))
        graph = build_graph([edges], 2, 0, np.array([3]))
        objective = Objective((1.0,), np.array([3]), 5, objective_gamma)
        sol = ex_zero_discount(graph, objective)
        assert sol.guarantee.startswith("no optimality claimed")
        assert sol.stats["optimal_conditions"] is False
        assert sol.actions.tolist() == [0, 0] and sol.reached_goal
        if objective_gamma > 0:
            assert sol.ret == 1.0 < exact(graph, objective).ret
        if model_gamma > 0:
            assert "term 0: γ = 0.9" in sol.guarantee
        if objective_gamma > 0:
            assert f"objective γ = {objective_gamma}" in sol.guarantee


def test_trained_with_a_discount_claims_nothing() -> None:
    mdp = make_grid(4)
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    q = train_tabular(mdp, mdp.rewards["gold"], TabularConfig(episodes=200), recorder)
    b = recorder.all_edges(q)
    graph = build_graph([b.model_edges(0.99)],
                        mdp.n_actions, mdp.start, mdp.goals)
    sol = ex_zero_discount(graph, Objective((1.0,), mdp.goals, mdp.horizon, 0.0))
    assert sol.guarantee.startswith("no optimality claimed: models trained with γ ≠ 0")


def one_term(edges: dict[tuple[int, int], tuple[int, float]], n_actions: int, start: int,
             goals: list[int], q: list[float] | None = None):
    keys = sorted(edges)
    r = np.array([edges[k][1] for k in keys])
    e = ModelEdges(np.array([k[0] for k in keys]), np.array([k[1] for k in keys]),
                   np.array([edges[k][0] for k in keys]), np.array(q) if q else r.copy(), r,
                   np.ones(len(keys), np.int64), 0.0, TermMeta(gamma=0.0))
    return build_graph([e], n_actions, start, np.array(goals))


def test_stops_at_dead_ends_cycles_and_the_horizon() -> None:
    # 0 → 1 (dead end) pays 5; 0 → 2 → goal 3 pays 1
    g = one_term({(0, 0): (1, 5.0), (0, 1): (2, 1.0), (2, 0): (3, 1.0)}, 2, 0, [3])
    sol = ex_zero_discount(g, Objective((1.0,), np.array([3]), 10, 0.0))
    assert not sol.reached_goal and sol.stats["stopped"] == "dead-end"
    assert sol.states.tolist() == [0, 1] and sol.ret == 5.0
    # a cycle 0 ⇄ 1 that Q prefers over the goal
    g = one_term({(0, 0): (1, 5.0), (1, 0): (0, 5.0), (0, 1): (2, 1.0)}, 2, 0, [2])
    sol = ex_zero_discount(g, Objective((1.0,), np.array([2]), 10**12, 0.0))
    assert not sol.reached_goal and sol.stats["stopped"] == "cycle"
    assert sol.states.tolist() == [0, 1, 0]
    sol = ex_zero_discount(g, Objective((1.0,), np.array([2]), 1, 0.0))
    assert sol.stats["stopped"] == "horizon" and len(sol.edges) == 1
    # and the goal when Q leads there
    sol = ex_zero_discount(g, Objective((-1.0,), np.array([2]), 10, 0.0))
    assert sol.reached_goal and sol.stats["stopped"] == "goal" and sol.ret == -1.0


def test_no_step_at_all_raises_and_a_goal_start_is_the_empty_path() -> None:
    g = one_term({(0, 0): (1, 5.0)}, 1, 0, [1])
    with pytest.raises(NoPathError):
        ex_zero_discount(g, Objective((1.0,), np.array([1]), 0, 0.0))
    g2 = one_term({(0, 0): (1, 5.0)}, 1, 1, [7])  # the start has no out-edge
    with pytest.raises(NoPathError):
        ex_zero_discount(g2, Objective((1.0,), np.array([7]), 5, 0.0))
    sol = ex_zero_discount(g, Objective((1.0,), np.array([0, 1]), 5, 0.0))
    assert sol.edges.tolist() == [] and sol.reached_goal and sol.ret == 0.0


def test_ties_go_to_the_lowest_action_and_stats() -> None:
    g = one_term({(0, 0): (1, 1.0), (0, 1): (2, 1.0), (0, 2): (1, 1.0)}, 3, 0, [1, 2])
    sol = ex_zero_discount(g, Objective((1.0,), np.array([1, 2]), 3, 0.0))
    assert sol.actions.tolist() == [0]
    assert sol.stats["candidates"] == 1 and sol.stats["paths_total"] == 3
    assert sol.stats["pruned_pct"] == pytest.approx(100 * (1 - 1 / 3))
    assert sol.stats["solve_ms"] >= 0


def test_walks_on_q_not_on_rewards() -> None:
    g = one_term({(0, 0): (1, 9.0), (0, 1): (2, 1.0)}, 2, 0, [1, 2], q=[0.0, 3.0])
    sol = ex_zero_discount(g, Objective((1.0,), np.array([1, 2]), 3, 0.0))
    assert sol.actions.tolist() == [1] and sol.ret == 1.0  # scored on the stored rewards


def test_overflowing_weights_are_refused() -> None:
    g = one_term({(0, 0): (1, 1.0)}, 1, 0, [1], q=[1e300])
    with pytest.raises(SolverLimitError) as info:
        ex_zero_discount(g, Objective((1e10,), np.array([1]), 3, 0.0))
    assert info.value.limit == "overflow"
    with pytest.raises(ValueError):
        ex_zero_discount(g, Objective((1.0, 2.0), np.array([1]), 3, 0.0))
