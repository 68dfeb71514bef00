"""ex-nonzero-discount (app/solvers/nonzero_discount.py) and its bounds (app/solvers/bounds.py).

Soundness is checked against the truth the solver never sees: on random DAGs the terms are
trained here by a tabular Q-learning / SARSA simulator (the update of app/rl/agents.py) on known
rewards; the solver gets only q (rewards hidden, visits sometimes hidden), and every bound must
contain the true value: ``LB ≤ Q*_c ≤ UB`` computed from the known rewards, and the true visit
count within ``[MinItr, MaxItr]``.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import Graph, ModelEdges, TermMeta, build_graph
from app.core.mdp import TabularMDP
from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig, train_tabular
from app.rl.evaluate import full_graph
from app.rl.recorder import EdgeRecorder
from app.solvers.bounds import env_facts, learned_fraction, visit_bounds
from app.solvers.common import NoPathError, Objective, SolverLimitError, SolverOptions
from app.solvers.exact import exact
from app.solvers.nonzero_discount import analyse, count_paths, ex_nonzero_discount
from tests.randgraphs import Key, Problem, problems, random_problem

TOL = 1e-7


# --- an independent reference: plain recursion over the graph's arrays ------------------------


def reference_q(graph: Graph, rc: np.ndarray, goal: np.ndarray, gamma: float,
                steps: int | None = None) -> np.ndarray:
    """``Q*_c`` of every edge (``steps`` left, or unconstrained), by memoised recursion."""
    inf = float("-inf")
    memo: dict[tuple[int, int | None], float] = {}

    def value(s: int, k: int | None) -> float:
        if goal[s]:
            return 0.0
        if k == 0:
            return inf
        key = (s, k)
        if key not in memo:
            best = inf
            for e in range(graph.indptr[s], graph.indptr[s + 1]):
                best = max(best, q_edge(e, None if k is None else k - 1))
            memo[key] = best
        return memo[key]

    def q_edge(e: int, k: int | None) -> float:
        v = value(int(graph.dst[e]), k)
        if v == inf:
            return inf
        return float(rc[e]) + (0.0 if gamma == 0 else gamma * v)

    return np.array([q_edge(e, None if steps is None else steps - 1)
                     for e in range(graph.n_edges)])


def check_contains(graph: Graph, analysis, rc_true: np.ndarray, goal, gamma: float,
                   horizon: int) -> None:
    rows = range(analysis.q_lo.shape[0])
    for row in rows:
        truth = reference_q(graph, rc_true, goal, gamma,
                            steps=row + 1 if analysis.layered else None)
        lo, hi = analysis.q_lo[row], analysis.q_hi[row]
        scale = 1.0 + np.abs(np.where(np.isfinite(truth), truth, 0.0))
        fin = np.isfinite(truth)
        assert np.all(lo[fin] <= truth[fin] + TOL * scale[fin]), (row, lo, truth)
        assert np.all(truth[fin] <= hi[fin] + TOL * scale[fin]), (row, truth, hi)
        # an edge into no goal is −∞ for every bound alike (reachability is structural)
        assert np.all(np.isneginf(lo[~fin]) & np.isneginf(hi[~fin]))


def surviving_best(graph: Graph, analysis, rc: np.ndarray, goal, gamma: float,
                   horizon: int) -> float:
    """The best return over the paths ForwardLookUp keeps, by brute force."""
    best = float("-inf")

    def dfs(s: int, depth: int, ret: float) -> None:
        nonlocal best
        if goal[s]:
            best = max(best, ret)
            return
        left = horizon - depth
        if left == 0:
            return
        for e in range(graph.indptr[s], graph.indptr[s + 1]):
            row = left - 1 if analysis.layered else 0
            if analysis.keep[row, e]:
                dfs(int(graph.dst[e]), depth + 1, ret + gamma**depth * float(rc[e]))

    dfs(graph.start, 0, 0.0)
    return best


def objective_of(p: Problem) -> Objective:
    return Objective(p.weights, p.goal_array(), p.horizon, p.gamma)


# --- stored rewards: exact bounds, exact's return ---------------------------------------------


def check_stored(p: Problem) -> None:
    graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
    objective = objective_of(p)
    goal = objective.goal_mask(graph)
    analysis = analyse(graph, objective)
    rc = graph.composed_reward(p.weights)
    assert analysis.exact_bounds
    np.testing.assert_array_equal(analysis.q_lo, analysis.q_hi)  # tight
    check_contains(graph, analysis, rc, goal, p.gamma, p.horizon)
    try:
        want = exact(graph, objective)
    except NoPathError:
        with pytest.raises(NoPathError):
            ex_nonzero_discount(graph, objective)
        return
    sol = ex_nonzero_discount(graph, objective, SolverOptions(max_candidates=10**9))
    assert math.isclose(sol.ret, want.ret, rel_tol=0, abs_tol=1e-9), (sol.ret, want.ret)
    assert sol.reached_goal and len(sol.edges) <= p.horizon
    assert sol.solver == "ex-nonzero-discount"
    assert sol.stats["bounds"] == "stored-rewards"
    assert sol.stats["candidates"] == count_surviving(graph, analysis, goal, p.horizon)
    assert 0.0 <= float(sol.stats["pruned_pct"]) < 100.0
    assert sol.guarantee.startswith("optimal over the stored graph")


def count_surviving(graph, analysis, goal, horizon: int) -> int:
    def n(s: int, left: int) -> int:
        if goal[s]:
            return 1
        if left == 0:
            return 0
        row = left - 1 if analysis.layered else 0
        return sum(n(int(graph.dst[e]), left - 1)
                   for e in range(graph.indptr[s], graph.indptr[s + 1])
                   if analysis.keep[row, e])

    return n(graph.start, horizon)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(dag=True))
def test_stored_rewards_bounds_are_tight_and_return_equals_exact(p: Problem) -> None:
    check_stored(p)


@pytest.mark.parametrize("chunk", range(2))
def test_stored_rewards_seeded_sweep(chunk: int) -> None:
    rng = np.random.default_rng(500 + chunk)
    for _ in range(200):
        check_stored(random_problem(rng, dag=True))


# --- hidden rewards: models trained here on known rewards -------------------------------------


def train_on(p: Problem, rewards: dict[Key, float], algorithm: str, alpha: float, gamma: float,
             episodes: int, horizon: int, epsilon: float, rng: np.random.Generator,
             ) -> tuple[dict[Key, float], Counter]:
    """Tabular training exactly as app/rl/agents.py updates (Q from 0, goals terminal, no
    bootstrap past a goal or into a dead end), on the base model of a problem."""
    adj: dict[int, list[int]] = defaultdict(list)
    for s, a in sorted(p.base):
        adj[s].append(a)
    goals = set(p.goals)
    q: dict[Key, float] = defaultdict(float)
    visits: Counter = Counter()

    def choose(s: int) -> int:
        acts = adj[s]
        if rng.random() < epsilon:
            return acts[int(rng.integers(len(acts)))]
        top = max(q[(s, a)] for a in acts)
        best = [a for a in acts if q[(s, a)] == top]
        return best[int(rng.integers(len(best)))]

    for _ in range(episodes):
        s = p.start
        if s in goals or not adj[s]:
            break
        a = choose(s)
        steps = 0
        while True:
            s2, r = p.base[(s, a)], rewards[(s, a)]
            steps += 1
            done = s2 in goals
            acts2 = adj[s2]
            a2 = choose(s2) if acts2 and not done else -1
            if done or not acts2:
                target = r
            elif algorithm == "sarsa":
                target = r + gamma * q[(s2, a2)]
            else:
                target = r + gamma * max(q[(s2, b)] for b in acts2)
            q[(s, a)] += alpha * (target - q[(s, a)])
            visits[(s, a)] += 1
            if done or steps >= horizon or a2 < 0:
                break
            s, a = s2, a2
    return dict(q), visits


def trained_terms(p: Problem, rng: np.random.Generator, *, hide_visits: float = 0.5,
                  dense: float = 0.2, stored: float = 0.2, train_horizon: int | None = None):
    """Per term: (edges with rewards hidden, the same with true rewards, true visits)."""
    hidden, truth, true_visits = [], [], []
    horizon = train_horizon if train_horizon is not None else int(rng.integers(1, 10))
    for _ in p.weights:
        algorithm = "sarsa" if rng.random() < 0.3 else "q-learning"
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0, rng.random()]))
        alpha = float(rng.choice([0.1, 0.5, 1.0, rng.uniform(0.01, 1.0)]))
        episodes = int(rng.integers(1, 40))
        sign = 1.0 if rng.random() < 0.6 else -1.0
        rewards = {}
        for k in p.base:
            r = float(rng.integers(0, 11)) * (0 if rng.random() < 0.2 else 1)
            # γ = 0 needs no sign assumption: let those have rewards of both signs
            rewards[k] = r * (sign if gamma > 0 else float(rng.choice([-1.0, 1.0])))
        q, visits = train_on(p, rewards, algorithm, alpha, gamma, episodes, horizon,
                             float(rng.choice([1.0, 0.5, 0.1])), rng)
        keys = sorted(p.base) if rng.random() < dense else sorted(visits)
        keys = [keys[i] for i in rng.permutation(len(keys))]
        n = len(keys)
        shown = np.array([visits[k] for k in keys], dtype=np.int64).reshape(n)
        if rng.random() < hide_visits:
            shown = np.zeros(n, dtype=np.int64)
        base = ModelEdges(
            src=np.array([k[0] for k in keys], dtype=np.int64).reshape(n),
            action=np.array([k[1] for k in keys], dtype=np.int64).reshape(n),
            dst=np.array([p.base[k] for k in keys], dtype=np.int64).reshape(n),
            q=np.array([q.get(k, 0.0) for k in keys], dtype=np.float64).reshape(n),
            reward=np.array([rewards[k] for k in keys], dtype=np.float64).reshape(n),
            visits=shown, gamma=gamma,
            meta=TermMeta(algorithm=algorithm, gamma=gamma, alpha=alpha, episodes=episodes),
        )
        truth.append(base)
        if rng.random() < stored:
            hidden.append(base)
        else:
            reward = base.reward.copy()
            mix = rng.random() < 0.15  # a few rewards stored, the rest missing
            reward[~(rng.random(n) < 0.3) if mix else slice(None)] = np.nan
            if not np.isnan(reward).any() and n:
                reward[0] = np.nan
            hidden.append(replace(base, reward=reward))
        true_visits.append({k: visits[k] for k in keys})
    return hidden, truth, true_visits, horizon


def problem_env(p: Problem, horizon: int) -> TabularMDP:
    """The problem's base model as an env (labels < 41 are its state ids)."""
    n = 41
    next_state = np.full((n, p.n_actions), -1, dtype=np.int64)
    for (s, a), d in p.base.items():
        next_state[s, a] = d
    goals = np.array(sorted(g for g in p.goals if g < n), dtype=np.int64)
    return TabularMDP(name="dag", kind="test", next_state=next_state, rewards={}, start=p.start,
                      goals=goals, horizon=horizon, action_names=("a",) * p.n_actions)


def check_hidden(p: Problem, rng: np.random.Generator) -> bool:
    hidden, truth, true_visits, train_horizon = trained_terms(p, rng)
    goals = p.goal_array()
    graph = build_graph(hidden, p.n_actions, p.start, goals)
    true_graph = build_graph(truth, p.n_actions, p.start, goals)
    for field in ("states", "indptr", "dst", "action"):
        np.testing.assert_array_equal(getattr(graph, field), getattr(true_graph, field))
    objective = objective_of(p)
    goal = objective.goal_mask(graph)
    env = problem_env(p, train_horizon) if rng.random() < 0.5 else None

    # MinItr ≤ true visits ≤ MaxItr
    facts = env_facts(graph, env)
    src = graph.states[graph.src_of(np.arange(graph.n_edges))]
    for i in range(graph.n_terms):
        vb = visit_bounds(graph, i, facts)
        true = np.array([true_visits[i].get((int(s), int(a)), 0)
                         for s, a in zip(src, graph.action, strict=True)])
        assert np.all(vb.lo <= true), (vb.lo, true, vb.rules)
        assert np.all(true <= vb.hi), (vb.hi, true, vb.rules)

    # the true rewards lie in each term's interval
    analysis = analyse(graph, objective, env)
    for t, r in zip(analysis.terms, true_graph.reward, strict=True):
        assert np.all(t.lo <= r + TOL * (1 + abs(r))), (t.note, t.lo, r)
        assert np.all(r <= t.hi + TOL * (1 + abs(r))), (t.note, t.hi, r)

    # LB ≤ Q*_c ≤ UB with Q*_c from the true rewards
    rc_true = true_graph.composed_reward(p.weights)
    check_contains(graph, analysis, rc_true, goal, p.gamma, p.horizon)

    # pruning never loses the true optimum
    try:
        best_true = exact(true_graph, objective).ret
    except NoPathError:
        with pytest.raises(NoPathError):
            ex_nonzero_discount(graph, objective)
        return False
    kept_best = surviving_best(graph, analysis, rc_true, goal, p.gamma, p.horizon)
    assert math.isclose(kept_best, best_true, rel_tol=1e-9, abs_tol=1e-9), (kept_best, best_true)
    sol = ex_nonzero_discount(graph, objective, SolverOptions(max_candidates=10**9))
    rc = graph.composed_reward(p.weights)
    assert math.isclose(sol.ret, surviving_best(graph, analysis, rc, goal, p.gamma, p.horizon),
                        rel_tol=1e-9, abs_tol=1e-9)
    assert sol.reached_goal
    if not analysis.exact_bounds:
        assert sol.stats["bounds"] == "inferred-from-q"
        assert "no optimality for the true rewards is claimed" in sol.guarantee
    return True


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(dag=True), st.integers(0, 2**32 - 1))
def test_inferred_bounds_contain_the_true_values(p: Problem, seed: int) -> None:
    check_hidden(p, np.random.default_rng(seed))


@pytest.mark.parametrize("chunk", range(3))
def test_inferred_bounds_seeded_sweep(chunk: int) -> None:
    rng = np.random.default_rng(900 + chunk)
    solved = 0
    for _ in range(250):
        solved += check_hidden(random_problem(rng, dag=True), rng)
    assert solved > 40


def test_learned_fraction() -> None:
    assert learned_fraction(np.array([0.0, 1.0, 2.0, np.inf]), 0.1).tolist() == pytest.approx(
        [0.0, 0.1, 0.19, 1.0])
    assert learned_fraction(np.array([0.0, 1.0, 7.0]), 1.0).tolist() == [0.0, 1.0, 1.0]


# --- real trained models ----------------------------------------------------------------------


@cache
def trained_grid(size: int, task: str, algorithm: str, episodes: int, seed: int, moves: int = 2):
    mdp = make_grid(size, moves=moves)
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    config = TabularConfig(algorithm=algorithm, episodes=episodes, seed=seed)  # γ = 0.99
    q = train_tabular(mdp, mdp.rewards[task], config, recorder)
    batch = recorder.all_edges(q)
    meta = TermMeta(task=task, algorithm=algorithm, gamma=config.gamma, alpha=config.alpha,
                    episodes=episodes)
    edges = batch.model_edges(config.gamma, meta)
    return mdp, edges


def hide(edges: ModelEdges, visits: bool) -> ModelEdges:
    return replace(edges, reward=np.full(len(edges), np.nan),
                   visits=np.zeros(len(edges), np.int64) if visits else edges.visits)


@pytest.mark.parametrize("algorithm", ["q-learning", "sarsa"])
@pytest.mark.parametrize("episodes", [1, 3, 10, 60])
@pytest.mark.parametrize("moves", [2, 4])
def test_visit_bounds_contain_true_visits_of_trained_grids(algorithm, episodes, moves) -> None:
    """MinItr ≤ η ≤ MaxItr on models trained by train_tabular (γ = 0.99, visits hidden), with
    and without the env's model; and the rules do bite."""
    tight_lo = tight_hi = 0
    for size in (3, 4, 5):
        for task in ("path", "gold"):
            mdp, edges = trained_grid(size, task, algorithm, episodes, size, moves)
            graph = build_graph([hide(edges, visits=True)], mdp.n_actions, mdp.start, mdp.goals)
            src = graph.states[graph.src_of(np.arange(graph.n_edges))]
            key = dict(zip(zip(edges.src.tolist(), edges.action.tolist(), strict=True),
                           edges.visits.tolist(), strict=True))
            true = np.array([key[(int(s), int(a))]
                             for s, a in zip(src, graph.action, strict=True)])
            for env in (mdp, None):
                vb = visit_bounds(graph, 0, env_facts(graph, env))
                assert np.all(vb.lo <= true) and np.all(true <= vb.hi), vb.rules
                tight_lo += int((vb.lo > 1).sum())
                tight_hi += int(np.isfinite(vb.hi).sum())
    if moves == 2:
        assert tight_hi > 0
        if episodes > 1:
            assert tight_lo > 0  # the flow rule on the grid's last row and column


@pytest.mark.parametrize("algorithm", ["q-learning", "sarsa"])
@pytest.mark.parametrize("hide_visits", [False, True])
def test_inferred_bounds_on_trained_grids(algorithm, hide_visits) -> None:
    """Grid models trained by train_tabular with rewards (and visits) hidden: the true
    rewards and the true composed values lie within the bounds, the true optimum survives."""
    for size in (3, 5):
        for tasks, weights in ((("path", "gold"), (1.0, 1.0)), (("gold", "hazard"), (2.0, 3.0)),
                               (("path", "step-cost"), (0.5, 1.0)), (("gold", "path"), (1, -1))):
            models = [trained_grid(size, t, algorithm, 300, 7) for t in tasks]
            mdp = models[0][0]
            if "hazard" in tasks or "step-cost" in tasks:
                mdp = make_grid(size)
                models = []
                for t in tasks:
                    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
                    cfg = TabularConfig(algorithm=algorithm, episodes=300, seed=3)
                    q = train_tabular(mdp, mdp.rewards[t], cfg, recorder)
                    b = recorder.all_edges(q)
                    meta = TermMeta(task=t, algorithm=algorithm, gamma=cfg.gamma,
                                    alpha=cfg.alpha, episodes=300)
                    models.append((mdp, b.model_edges(cfg.gamma, meta)))
            terms = [hide(e, hide_visits) for _, e in models]
            graph = build_graph(terms, mdp.n_actions, mdp.start, mdp.goals)
            true_graph = build_graph([e for _, e in models], mdp.n_actions, mdp.start,
                                     mdp.goals)
            for gamma in (1.0, 0.9):
                objective = Objective(weights, mdp.goals, mdp.horizon, gamma)
                analysis = analyse(graph, objective, mdp)
                assert not analysis.exact_bounds
                goal = objective.goal_mask(graph)
                rc_true = true_graph.composed_reward(weights)
                check_contains(graph, analysis, rc_true, goal, gamma, mdp.horizon)
                best = surviving_best(graph, analysis, rc_true, goal, gamma, mdp.horizon)
                assert math.isclose(best, exact(true_graph, objective).ret, abs_tol=1e-9)


# --- grids with stored rewards: only optimal paths are enumerated -----------------------------


def optimal_paths(graph: Graph, rc, goal, gamma: float) -> tuple[int, np.ndarray]:
    """How many optimal paths, and which edges are optimal at their state (brute force)."""
    q = reference_q(graph, rc, goal, gamma)
    n = graph.n_states
    v = np.full(n, -np.inf)
    for s in range(n):
        e0, e1 = graph.indptr[s], graph.indptr[s + 1]
        v[s] = 0.0 if goal[s] else (q[e0:e1].max() if e1 > e0 else -np.inf)
    src = graph.src_of(np.arange(graph.n_edges))
    optimal = np.isfinite(q) & ~goal[src] & np.isclose(q, v[src], rtol=0, atol=1e-9)

    @cache
    def count(s: int) -> int:
        if goal[s]:
            return 1
        return sum(count(int(graph.dst[e])) for e in range(graph.indptr[s], graph.indptr[s + 1])
                   if optimal[e])

    return count(graph.start), optimal


@pytest.mark.parametrize("size", [2, 3, 4, 6, 8, 10])
@pytest.mark.parametrize(
    ("tasks", "weights", "gamma"),
    [
        (("path", "gold"), (1.0, 1.0), 1.0),
        (("path", "gold"), (1.0, 1.0), 0.99),
        (("path", "gold"), (2.0, 3.0), 1.0),
        (("path", "gold"), (0.5, 1.0), 0.9),
        (("gold", "hazard", "step-cost"), (1.0, 1.0, 0.5), 1.0),
        (("gold", "path"), (1.0, -1.0), 1.0),
        (("path", "gold"), (1.0, 1.0), 0.0),
    ],
)
def test_grid_stored_rewards_enumerate_only_optimal_paths(size, tasks, weights, gamma) -> None:
    mdp = make_grid(size, hazard_seed=size)
    graph = full_graph(mdp, list(tasks))
    objective = Objective(weights, mdp.goals, mdp.horizon, gamma)
    goal = objective.goal_mask(graph)
    rc = graph.composed_reward(weights)
    n_optimal, optimal = optimal_paths(graph, rc, goal, gamma)
    sol = ex_nonzero_discount(graph, objective)
    assert sol.ret == pytest.approx(exact(graph, objective).ret, abs=1e-9)
    assert sol.stats["candidates"] == n_optimal
    analysis = analyse(graph, objective)
    src = graph.src_of(np.arange(graph.n_edges))
    live = np.isfinite(analysis.q_hi[0]) & ~goal[src]
    np.testing.assert_array_equal(analysis.keep[0][live], optimal[live])  # every other pruned
    total = math.comb(2 * size - 2, size - 1)
    assert sol.stats["paths_total"] == total
    assert sol.stats["pruned_pct"] == pytest.approx(100 * (1 - n_optimal / total))
    if tasks == ("path", "gold") and gamma == 1.0 and weights == (1.0, 1.0):
        assert n_optimal == 2 ** (size - 1)  # the staircases along the diagonal
        assert sol.ret == 3 * size + 195


def test_binding_horizon_prunes_per_steps_left() -> None:
    """long: 0 → 2 → 3 → 4 (goal) pays 10 a step; short: 0 → 4 pays 1."""
    base = {(0, 0): 4, (0, 1): 2, (2, 0): 3, (3, 0): 4}
    rewards = {(0, 0): 1.0, (0, 1): 10.0, (2, 0): 10.0, (3, 0): 10.0}
    edges = ModelEdges(np.array([k[0] for k in base]), np.array([k[1] for k in base]),
                       np.array(list(base.values())), np.zeros(4), np.array(list(rewards.values())),
                       np.ones(4, np.int64), 0.9)
    graph = build_graph([edges], 2, 0, np.array([4]))
    for h, want, layered in ((3, 30.0, False), (2, 1.0, True), (5, 30.0, False)):
        objective = Objective((1.0,), np.array([4]), h)
        sol = ex_nonzero_discount(graph, objective)
        assert sol.ret == want and sol.stats["horizon_binds"] is layered
        assert sol.stats["candidates"] == 1
    with pytest.raises(NoPathError):
        ex_nonzero_discount(graph, Objective((1.0,), np.array([4]), 0))
    sol = ex_nonzero_discount(graph, Objective((1.0,), np.array([0, 4]), 0))
    assert sol.edges.tolist() == [] and sol.reached_goal


# --- errors -----------------------------------------------------------------------------------


def test_budget_error_reports_surviving_paths() -> None:
    mdp = make_grid(8)
    graph = full_graph(mdp, ["path", "gold"])
    objective = Objective((1.0, 1.0), mdp.goals, mdp.horizon)
    with pytest.raises(SolverLimitError) as info:
        ex_nonzero_discount(graph, objective, SolverOptions(max_candidates=100))
    assert info.value.limit == "max_candidates"
    assert "128 start-to-goal paths survive pruning" in str(info.value)
    assert "3432" in str(info.value) and "max_candidates = 100" in str(info.value)
    sol = ex_nonzero_discount(graph, objective, SolverOptions(max_candidates=128))
    assert sol.stats["candidates"] == 128


def test_budget_error_on_a_huge_grid_without_enumerating() -> None:
    mdp = make_grid(60)
    graph = full_graph(mdp, ["path", "gold"])
    with pytest.raises(SolverLimitError, match=r"5.76e\+17 start-to-goal paths survive"):
        ex_nonzero_discount(graph, Objective((1.0, 1.0), mdp.goals, mdp.horizon))


def test_cycle_is_refused() -> None:
    edges = ModelEdges(np.array([0, 0, 1]), np.array([0, 1, 0]), np.array([1, 2, 0]),
                       np.zeros(3), np.ones(3), np.ones(3, np.int64), 0.9)
    graph = build_graph([edges], 2, 0, np.array([2]))
    assert not graph.is_dag
    with pytest.raises(SolverLimitError) as info:
        ex_nonzero_discount(graph, Objective((1.0,), np.array([2]), 10))
    assert info.value.limit == "cycle"
    assert "cycle" in str(info.value) and "exact" in str(info.value)
    assert "Lemma 3" in str(info.value)


def test_four_move_grid_is_refused() -> None:
    mdp = make_grid(3, moves=4)
    graph = full_graph(mdp, ["path", "gold"])
    with pytest.raises(SolverLimitError, match="cycle"):
        ex_nonzero_discount(graph, Objective((1.0, 1.0), mdp.goals, mdp.horizon))


def test_count_paths() -> None:
    mdp = make_grid(5)
    graph = full_graph(mdp, ["path"])
    goal = Objective((1.0,), mdp.goals, 100).goal_mask(graph)
    assert count_paths(graph, goal, 100) == math.comb(8, 4)
    assert count_paths(graph, goal, 7) == 0
    assert count_paths(graph, goal, 8) == math.comb(8, 4)
    # with cycles: paths of at most h steps, against brute force
    mdp = make_grid(3, moves=4)
    graph = full_graph(mdp, ["path"])
    goal = Objective((1.0,), mdp.goals, 1).goal_mask(graph)

    def brute(s: int, left: int) -> int:
        if goal[s]:
            return 1
        return 0 if left == 0 else sum(brute(int(graph.dst[e]), left - 1)
                                       for e in range(graph.indptr[s], graph.indptr[s + 1]))

    for h in range(9):
        assert count_paths(graph, goal, h) == brute(graph.start, h)
    assert count_paths(graph, goal, 10**12) is None  # too much work to count


def test_unbounded_terms_prune_nothing_they_touch() -> None:
    """A model with no α (or not tabular) cannot be bounded: its terms prune nothing."""
    mdp, edges = trained_grid(4, "path", "q-learning", 200, 1)
    blind = replace(hide(edges, visits=False), meta=replace(edges.meta, alpha=None))
    graph = build_graph([blind], mdp.n_actions, mdp.start, mdp.goals)
    objective = Objective((1.0,), mdp.goals, mdp.horizon)
    sol = ex_nonzero_discount(graph, objective)
    assert sol.stats["candidates"] == math.comb(6, 3) and sol.stats["pruned_pct"] == 0.0
    assert "not bounded" in sol.guarantee
