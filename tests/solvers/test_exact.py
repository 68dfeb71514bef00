"""The exact composer (app/solvers/exact.py) against brute-force enumeration of every path.

The objective (DESIGN.md): maximise ``Σ_t γ^t Σ_i w_i r_i`` over paths of at most ``horizon``
steps from the start over the edges every term recorded, ending on entering a goal; goals are
absorbing, so a path stops at the first goal it enters (the empty path if the start is one).
"""

from __future__ import annotations

import importlib
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import ModelEdges, build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import full_graph, path_return, true_optimum
from app.solvers import SOLVERS, NoPathError, Objective, SolverLimitError, exact
from tests.randgraphs import (
    Problem,
    Step,
    all_paths,
    graph_and_objective,
    model_edges,
    problems,
    random_problem,
)


def brute_force(p: Problem) -> list[tuple[list[Step], float]]:
    """Every path from the start of at most ``horizon`` steps that ends at a goal, with its
    composed return."""
    return [(path, sum(w * r for w, r in zip(p.weights, rets, strict=True)))
            for path, rets in all_paths(p)]


def score(p: Problem, path: list[Step], term: int | None = None) -> float:
    common = p.common
    total = 0.0
    for t, (s, a, _d) in enumerate(path):
        rs = common[(s, a)][1]
        r = rs[term] if term is not None else sum(
            w * r for w, r in zip(p.weights, rs, strict=True))
        total += p.gamma**t * r
    return total


def check_against_brute_force(p: Problem):
    graph, objective = graph_and_objective(p)
    paths = brute_force(p)
    if not paths:
        with pytest.raises(NoPathError):
            exact(graph, objective)
        return None, paths
    sol = exact(graph, objective)
    best = max(ret for _, ret in paths)
    assert math.isclose(sol.ret, best, rel_tol=0.0, abs_tol=1e-9), (sol.ret, best)
    # the path is a real path over the common edges, from the start, to a goal, in the horizon
    common = p.common
    states, actions = sol.states.tolist(), sol.actions.tolist()
    assert len(states) == len(actions) + 1 == len(sol.edges) + 1
    assert states[0] == p.start
    assert len(actions) <= p.horizon
    steps = []
    for t, a in enumerate(actions):
        assert (states[t], a) in common
        assert common[(states[t], a)][0] == states[t + 1]
        steps.append((states[t], a, states[t + 1]))
    assert states[-1] in p.goals
    assert not set(states[:-1]) & set(p.goals)  # goals are absorbing
    assert sol.reached_goal
    # its own path scores what it claims, in total, per step and per term
    assert math.isclose(score(p, steps), sol.ret, rel_tol=0.0, abs_tol=1e-9)
    for i in range(len(p.weights)):
        assert math.isclose(score(p, steps, i), sol.term_returns[i], rel_tol=0, abs_tol=1e-9)
    assert len(sol.step_rewards) == len(actions)
    assert sol.solver == "exact"
    expected_method = (
        "dag" if graph.is_dag and graph.max_depth is not None and graph.max_depth <= p.horizon
        else "backward-induction"
    )
    assert sol.stats["method"] == expected_method
    return sol, paths


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_exact_equals_brute_force(p: Problem) -> None:
    check_against_brute_force(p)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(dag=True, max_horizon=7))
def test_exact_equals_brute_force_on_dags(p: Problem) -> None:
    check_against_brute_force(p)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(dag=False, all_terms_full=True, gammas=st.sampled_from([1.0, 0.5, 0.0]),
                rewards="dyadic", weights=st.sampled_from([1.0, -1.0, 2.0, 0.5])))
def test_backward_induction_gives_a_shortest_optimal_path(p: Problem) -> None:
    """Exact arithmetic (dyadic rewards and weights, γ ∈ {0, ½, 1}): on graphs with cycles the
    path is optimal and, as documented, the shortest optimal one."""
    sol, paths = check_against_brute_force(p)
    if sol is None or sol.stats["method"] != "backward-induction":
        return
    best = max(ret for _, ret in paths)
    shortest = min(len(path) for path, ret in paths if ret == best)
    assert sol.ret == best
    assert len(sol.edges) == shortest


# --- by hand ----------------------------------------------------------------------------------


def graph_of(edges: dict[tuple[int, int], tuple[int, float]], n_actions: int, start: int,
             goals: list[int]):
    base = {k: d for k, (d, _r) in edges.items()}
    terms = [model_edges(base, {k: r for k, (_d, r) in edges.items()})]
    return build_graph(terms, n_actions, start, np.array(goals, dtype=np.int64))


def test_start_at_a_goal_is_the_empty_path() -> None:
    g = graph_of({(0, 0): (1, 5.0)}, 1, 0, [0, 1])
    sol = exact(g, Objective((1.0,), np.array([0, 1]), horizon=5))
    assert sol.edges.tolist() == [] and sol.states.tolist() == [0]
    assert sol.ret == 0.0 and sol.reached_goal


def test_no_goal_reachable_raises() -> None:
    g = graph_of({(0, 0): (1, 5.0), (1, 0): (0, 1.0)}, 1, 0, [7])
    with pytest.raises(NoPathError):
        exact(g, Objective((1.0,), np.array([7]), horizon=10))
    with pytest.raises(NoPathError):  # no goals at all
        exact(g, Objective((1.0,), np.array([], dtype=np.int64), horizon=10))
    assert issubclass(NoPathError, ValueError)


def test_positive_cycle_is_looped_as_long_as_the_horizon_allows() -> None:
    # 0 -a0-> 0 pays 1 (a self-loop), 0 -a1-> 1 (goal) pays 0
    g = graph_of({(0, 0): (0, 1.0), (0, 1): (1, 0.0)}, 2, 0, [1])
    for h in range(1, 7):
        sol = exact(g, Objective((1.0,), np.array([1]), horizon=h))
        assert sol.ret == h - 1 and len(sol.edges) == h
        assert sol.actions.tolist() == [0] * (h - 1) + [1]
        assert sol.stats["method"] == "backward-induction"
    sol = exact(g, Objective((1.0,), np.array([1]), horizon=100, gamma=0.5))
    assert sol.ret == pytest.approx(2.0)  # 1 + ½ + ¼ + … within 100 steps
    sol = exact(g, Objective((-1.0,), np.array([1]), horizon=100))
    assert sol.ret == 0.0 and sol.actions.tolist() == [1]  # negative weight: leave at once
    with pytest.raises(NoPathError):
        exact(g, Objective((1.0,), np.array([1]), horizon=0))


def test_binding_horizon_on_a_dag_takes_the_short_path() -> None:
    # long: 0 -> 2 -> 3 -> 4 (goal) pays 10 each; short: 0 -> 4 pays 1
    g = graph_of({(0, 0): (4, 1.0), (0, 1): (2, 10.0), (2, 0): (3, 10.0), (3, 0): (4, 10.0)},
                 2, 0, [4])
    assert g.is_dag and g.max_depth == 3
    goals = np.array([4])
    long = exact(g, Objective((1.0,), goals, horizon=3))
    assert long.ret == 30.0 and long.stats["method"] == "dag"
    short = exact(g, Objective((1.0,), goals, horizon=2))
    assert short.ret == 1.0 and short.stats["method"] == "backward-induction"
    assert exact(g, Objective((1.0,), goals, horizon=3, gamma=0.0)).ret == 10.0
    assert exact(g, Objective((-1.0,), goals, horizon=3)).ret == -1.0


def test_ties_go_to_the_lowest_action() -> None:
    g = graph_of({(0, 0): (1, 1.0), (0, 1): (2, 1.0), (0, 2): (1, 1.0)}, 3, 0, [1, 2])
    sol = exact(g, Objective((1.0,), np.array([1, 2]), horizon=1))
    assert sol.actions.tolist() == [0]


def test_weights_must_match_terms() -> None:
    g = graph_of({(0, 0): (1, 1.0)}, 1, 0, [1])
    with pytest.raises(ValueError):
        exact(g, Objective((1.0, 2.0), np.array([1]), horizon=1))


@pytest.mark.parametrize("cycle", [False, True])
def test_a_state_of_more_edges_than_a_byte_counts(cycle: bool) -> None:
    # the walk keeps each state's best edge as an offset among its edges: a byte each where
    # no state has over 256, wider here, where the best is the 288th
    rewards = np.random.default_rng(3).permutation(300).astype(float)
    rewards[[287, int(np.argmax(rewards))]] = rewards[[int(np.argmax(rewards)), 287]]
    edges = {(0, a): (1, float(r)) for a, r in enumerate(rewards)}
    if cycle:  # a way back: backward induction, not the DAG's one pass
        edges[(1, 0)] = (0, -1000.0)
    edges[(1, 1)] = (2, 0.0)
    g = graph_of(edges, 300, 0, [2])
    assert g.max_out_degree == 300 and g.is_dag is not cycle
    sol = exact(g, Objective((1.0,), np.array([2]), horizon=6))
    assert sol.actions.tolist() == [287, 1] and sol.ret == 299.0
    assert sol.stats["method"] == ("backward-induction" if cycle else "dag")


def test_value_table_limit(monkeypatch) -> None:
    # the package re-exports the function under the submodule's name: get the module itself
    exact_module = importlib.import_module("app.solvers.exact")
    g = graph_of({(0, 0): (0, 1.0), (0, 1): (1, 0.0)}, 2, 0, [1])
    monkeypatch.setattr(exact_module, "MAX_VALUE_TABLE", 10)
    with pytest.raises(SolverLimitError) as info:
        exact(g, Objective((1.0,), np.array([1]), horizon=10))
    assert info.value.limit == "horizon"


def test_registry() -> None:
    assert SOLVERS["exact"] is exact


# --- grids ------------------------------------------------------------------------------------


def bellman_dp(mdp, weights, gamma: float, horizon: int) -> float:
    """Finite-horizon backward induction in plain Python over the env's full model."""
    reward = mdp.composed_reward(weights).tolist()
    nxt = mdp.next_state.tolist()
    goal = set(mdp.goals.tolist())
    inf = float("-inf")
    v = [0.0 if s in goal else inf for s in range(mdp.n_states)]
    for _ in range(horizon):
        new = []
        for s in range(mdp.n_states):
            if s in goal:
                new.append(0.0)
                continue
            best = inf
            for a, d in enumerate(nxt[s]):
                if d >= 0 and v[d] != inf:
                    best = max(best, reward[s][a] + gamma * v[d])
            new.append(best)
        v = new
    return float(v[mdp.start])


def test_right_down_50x50_is_solved_by_the_dag_pass_quickly() -> None:
    g = make_grid(50)
    graph = full_graph(g, ["path", "gold"])
    objective = Objective((1.0, 1.0), g.goals, horizon=g.horizon)
    importlib.import_module("app.solvers.exact").warm_up()  # compile time is not solve time
    t0 = time.perf_counter()
    sol = exact(graph, objective)
    elapsed = time.perf_counter() - t0
    assert sol.stats["method"] == "dag"
    assert sol.ret == 3 * 50 + 195
    assert elapsed < 2.0


@pytest.mark.parametrize("size", [3, 4, 6])
def test_four_moves_optimum_is_3w_plus_195_by_backward_induction(size: int) -> None:
    """With four moves ``path`` still telescopes (2W − 3 + 100 on any path to the target) and
    at most W − 2 golds exist, so the optimum stays 3W + 195, reached by the staircase in
    2W − 2 steps; one step fewer cannot reach the target."""
    g = make_grid(size, moves=4)
    sol = true_optimum(g, {"path": 1.0, "gold": 1.0})
    assert sol.stats["method"] == "backward-induction"
    assert sol.ret == 3 * size + 195
    assert path_return(g, sol.states.tolist(), sol.actions.tolist(),
                       {"path": 1.0, "gold": 1.0}) == sol.ret
    # the walk takes a shortest optimal path
    assert len(sol.edges) == 2 * size - 2
    assert true_optimum(g, {"path": 1.0, "gold": 1.0}, horizon=2 * size - 2).ret == sol.ret
    with pytest.raises(NoPathError):
        true_optimum(g, {"path": 1.0, "gold": 1.0}, horizon=2 * size - 3)
    # a step cost makes length matter: 3W + 195 − (2W − 2)
    assert true_optimum(g, {"path": 1.0, "gold": 1.0, "step-cost": 1.0}).ret == size + 197


@pytest.mark.parametrize(
    ("weights", "gamma", "horizon"),
    [
        ({"path": 1.0, "gold": 1.0}, 1.0, 100),
        ({"path": 1.0, "gold": 1.0}, 0.9, 100),
        ({"gold": 1.0, "hazard": 1.0}, 1.0, 100),
        ({"gold": 5.0, "step-cost": 1.0, "hazard": 0.5}, 0.95, 100),
        ({"gold": 1.0, "path": -1.0}, 1.0, 37),  # wandering pays: the horizon binds
        ({"gold": 1.0, "path": -1.0}, 1.0, 12),
        ({"path": 1.0, "gold": 1.0}, 0.0, 100),
        ({"gold": 1.0}, 1.0, 10),
    ],
)
def test_four_moves_6x6_matches_a_plain_python_dp(weights, gamma, horizon) -> None:
    g = make_grid(6, moves=4, hazard_seed=1)
    expected = bellman_dp(g, weights, gamma, horizon)
    sol = true_optimum(g, weights, gamma=gamma, horizon=horizon)
    assert sol.stats["method"] == "backward-induction"
    assert math.isclose(sol.ret, expected, rel_tol=0.0, abs_tol=1e-9)
    assert len(sol.edges) <= horizon and sol.reached_goal
    assert math.isclose(
        path_return(g, sol.states.tolist(), sol.actions.tolist(), weights, gamma), sol.ret,
        rel_tol=0.0, abs_tol=1e-9,
    )


def test_stored_subgraph_optimum_never_exceeds_full_model() -> None:
    """Composing over fewer edges (what training recorded) cannot beat the env's optimum."""
    g = make_grid(5)
    rng = np.random.default_rng(0)
    s, a = np.nonzero(g.valid)
    full = true_optimum(g, {"path": 1.0, "gold": 1.0}).ret
    for _ in range(20):
        keep = rng.random(len(s)) < 0.8
        terms = [
            ModelEdges(s[keep], a[keep], g.next_state[s[keep], a[keep]], np.zeros(keep.sum()),
                       g.rewards[t][s[keep], a[keep]], np.ones(keep.sum(), np.int64), 0.99)
            for t in ("path", "gold")
        ]
        graph = build_graph(terms, g.n_actions, g.start, g.goals)
        try:
            sol = exact(graph, Objective((1.0, 1.0), g.goals, horizon=g.horizon))
        except NoPathError:
            continue
        assert sol.ret <= full


@pytest.mark.parametrize("chunk", range(4))
def test_exact_equals_brute_force_seeded_sweep(chunk: int) -> None:
    """Plain seeded draws next to hypothesis's: 4 × 250 more random problems."""
    rng = np.random.default_rng(1000 + chunk)
    solved = 0
    for _ in range(250):
        sol, _paths = check_against_brute_force(random_problem(rng))
        solved += sol is not None
    assert solved > 100  # the sweep really exercises the solver


def test_huge_horizon_on_a_dag_does_not_allocate_it() -> None:
    """On a DAG the horizon cannot bind past the longest path: a horizon of 10^13 is fine."""
    g = make_grid(4)
    sol = exact(full_graph(g, ["path", "gold"]), Objective((1.0, 1.0), g.goals, 10**13))
    assert sol.ret == 3 * 4 + 195 and sol.stats["method"] == "dag"


def test_negative_horizon_is_refused() -> None:
    with pytest.raises(ValueError):
        Objective((1.0,), np.array([1]), horizon=-1)
