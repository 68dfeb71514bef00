"""The baselines every composer is measured against (app/solvers/transfer.py, gpi.py,
scratch.py): transfer, GPI, training from scratch.

transfer is checked against plain-Python rollouts of each source's greedy policy; GPI against
the GPI theorem (never worse than any source policy; never better than exact); scratch for
determinism, validity and, on the real grid, reaching the paper's optimum.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import ModelEdges, TermMeta, build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig, train_tabular
from app.rl.recorder import EdgeRecorder
from app.solvers import (
    SOLVERS,
    NoPathError,
    Objective,
    SolverLimitError,
    SolverOptions,
    exact,
    gpi,
    scratch,
    transfer,
)
from app.solvers.gpi import NEVER, evaluate_policy
from app.solvers.scratch import training_config
from app.solvers.transfer import greedy_policies, source_rollouts
from tests import randgraphs
from tests.randgraphs import Problem, model_edges, problems

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
Key = tuple[int, int]


def with_q(p: Problem, seed: int, meta: TermMeta | None = None):
    """:func:`tests.randgraphs.with_q` with each term's meta ``meta``, or its own model id and
    task."""
    return randgraphs.with_q(p, seed, [meta or TermMeta(model_id=10 + i, task=f"t{i}")
                                       for i in range(len(p.term_edges))])


def python_rollout(p: Problem, q: dict[Key, float]) -> tuple[list[tuple[int, int]], bool]:
    """A source's greedy rollout over the common edges, by hand: argmax q, ties to the lowest
    action; stop at a goal, a dead end, the horizon or a revisited state."""
    common = p.common
    s, steps, seen = p.start, [], {p.start}
    goals = set(p.goals)
    while len(steps) < p.horizon and s not in goals:
        acts = sorted(a for (src, a) in common if src == s)
        if not acts:
            break
        a = max(acts, key=lambda a: (q[(s, a)], -a))
        steps.append((s, a))
        s = common[(s, a)][0]
        if s in seen:
            break
        seen.add(s)
    return steps, s in goals


def python_return(p: Problem, steps: list[tuple[int, int]]) -> float:
    common = p.common
    return sum(p.gamma**t * sum(w * r for w, r in zip(p.weights, common[k][1], strict=True))
               for t, k in enumerate(steps))


# --- transfer ---------------------------------------------------------------------------------


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_transfer_is_the_best_source_rollout(p: Problem, seed: int) -> None:
    graph, objective, qs = with_q(p, seed)
    expected = []
    for q in qs:
        steps, reached = python_rollout(p, q)
        expected.append((reached, python_return(p, steps), steps))
    rollouts = source_rollouts(graph, objective)
    for (reached, ret, steps), sol in zip(expected, rollouts, strict=True):
        assert sol.reached_goal == reached
        assert math.isclose(sol.ret, ret, rel_tol=0, abs_tol=1e-9)
        assert list(zip(sol.states[:-1].tolist(), sol.actions.tolist(), strict=True)) == steps
    sol = transfer(graph, objective)
    best = max(range(len(qs)), key=lambda i: (expected[i][0], expected[i][1], -i))
    assert sol.stats["source_term"] == best
    assert sol.stats["source_model"] == 10 + best and sol.stats["source_task"] == f"t{best}"
    assert sol.reached_goal == expected[best][0]
    assert math.isclose(sol.ret, expected[best][1], rel_tol=0, abs_tol=1e-9)
    assert sol.solver == "transfer" and "none" in sol.guarantee
    if sol.reached_goal:
        ref = exact(graph, objective)
        assert sol.ret <= ref.ret + 1e-9


def test_transfer_names_the_winning_source() -> None:
    # term 0's policy goes 0 -a0-> goal (composed 1); term 1's goes 0 -a1-> goal (composed 3)
    base = {(0, 0): 1, (0, 1): 1}
    a = model_edges(base, {(0, 0): 1.0, (0, 1): 0.0}, q={(0, 0): 1.0, (0, 1): 0.0})
    b = model_edges(base, {(0, 0): 0.0, (0, 1): 3.0}, q={(0, 0): 0.0, (0, 1): 3.0})
    graph = build_graph([replace(a, meta=TermMeta(model_id=7, task="path")),
                         replace(b, meta=TermMeta(model_id=8, task="gold"))], 2, 0,
                        np.array([1]))
    sol = transfer(graph, Objective((1.0, 1.0), np.array([1]), horizon=2))
    assert sol.actions.tolist() == [1] and sol.ret == 3.0
    assert (sol.stats["source_term"], sol.stats["source_model"], sol.stats["source_task"]) == (
        1, 8, "gold")
    assert sol.stats["sources_reaching_goal"] == 2


def test_transfer_that_never_reaches_a_goal_says_so() -> None:
    # the only policy loops 0 -> 1 -> 0; the goal 2 needs action 1 at state 1
    base = {(0, 0): 1, (1, 0): 0, (1, 1): 2}
    edges = model_edges(base, dict.fromkeys(base, 1.0),
                        q={(0, 0): 1.0, (1, 0): 5.0, (1, 1): 0.0})
    graph = build_graph([edges], 2, 0, np.array([2]))
    sol = transfer(graph, Objective((1.0,), np.array([2]), horizon=50))
    assert not sol.reached_goal and sol.states.tolist() == [0, 1, 0]  # stops on the loop
    assert sol.stats["sources_reaching_goal"] == 0


# --- gpi --------------------------------------------------------------------------------------


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_gpi_is_at_least_every_source_policy_and_at_most_exact(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    rollouts = source_rollouts(graph, objective)
    sol = gpi(graph, objective)
    assert sol.solver == "gpi"
    assert len(sol.edges) <= p.horizon
    reaching = [r for r in rollouts if r.reached_goal]
    if reaching:
        assert sol.reached_goal
        assert sol.ret >= max(r.ret for r in reaching) - 1e-9
    if sol.reached_goal:
        assert sol.ret <= exact(graph, objective).ret + 1e-9
    if "fallback" in sol.stats:
        # nothing to improve on: no action at the start leads where a source reaches a goal
        assert not reaching and not sol.reached_goal
        t = transfer(graph, objective)
        assert sol.edges.tolist() == t.edges.tolist() and sol.ret == t.ret


@SETTINGS
@given(problems(dag=True, all_terms_full=True), st.integers(0, 2**32 - 1))
def test_gpi_beats_best_transfer_on_dags_where_all_sources_reach_a_goal(
    p: Problem, seed: int
) -> None:
    graph, objective, _ = with_q(p, seed)
    rollouts = source_rollouts(graph, objective)
    if not all(r.reached_goal for r in rollouts):
        return
    assert gpi(graph, objective).ret >= transfer(graph, objective).ret - 1e-9


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_policy_evaluation_matches_following_the_policy(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    rc = graph.composed_reward(p.weights)
    goal = objective.goal_mask(graph)
    for policy in greedy_policies(graph):
        pv = evaluate_policy(graph, policy, rc, goal, p.gamma)
        for s in range(graph.n_states):
            # follow it by hand for at most n steps (a longer walk has looped)
            x, ret, t = s, 0.0, 0
            while not goal[x] and policy[x] >= 0 and t <= graph.n_states:
                ret += p.gamma**t * rc[policy[x]]
                x, t = int(graph.dst[policy[x]]), t + 1
            if goal[x]:
                assert pv.steps[s] == t
                assert math.isclose(pv.value[s], ret, rel_tol=1e-9, abs_tol=1e-9)
            else:
                assert pv.steps[s] == NEVER and pv.value[s] == -np.inf


def test_gpi_switches_sources_and_beats_both() -> None:
    """r_c: 0 -a0-> 1 pays 1, 0 -a1-> 2 pays 2, 1 -a0-> 2 pays 0, 1 -a1-> 2 pays 5. Source A
    takes a0 everywhere (return 1), source B a1 everywhere (return 2); GPI goes a0 then a1."""
    base = {(0, 0): 1, (0, 1): 2, (1, 0): 2, (1, 1): 2}
    rc = {(0, 0): 1.0, (0, 1): 2.0, (1, 0): 0.0, (1, 1): 5.0}
    qa = {(0, 0): 1.0, (0, 1): 0.0, (1, 0): 1.0, (1, 1): 0.0}
    qb = {(0, 0): 0.0, (0, 1): 1.0, (1, 0): 0.0, (1, 1): 1.0}
    graph = build_graph([model_edges(base, rc, q=qa),
                         model_edges(base, dict.fromkeys(base, 0.0), q=qb)],
                        2, 0, np.array([2]))
    objective = Objective((1.0, 1.0), np.array([2]), horizon=5)
    assert [r.ret for r in source_rollouts(graph, objective)] == [1.0, 2.0]
    sol = gpi(graph, objective)
    assert sol.actions.tolist() == [0, 1] and sol.ret == 6.0 == exact(graph, objective).ret
    assert sol.stats["sources_used"] == 2
    assert "at least as good as every source policy" in sol.guarantee
    # with one step left there is no room for the detour: GPI takes a1 straight to the goal
    assert gpi(graph, replace(objective, horizon=1)).ret == 2.0


def test_gpi_with_zero_discount_and_dead_ends_has_no_nans() -> None:
    base = {(0, 0): 1, (0, 1): 3, (1, 0): 2}  # 2 is a dead end, 3 the goal
    rewards = {(0, 0): 9.0, (0, 1): 1.0, (1, 0): 9.0}
    graph = build_graph([model_edges(base, rewards, q=rewards)], 2, 0, np.array([3]))
    objective = Objective((1.0,), np.array([3]), horizon=4, gamma=0.0)
    # the source heads for the dead end; GPI scores action 1 too, straight into the goal
    assert not transfer(graph, objective).reached_goal
    sol = gpi(graph, objective)
    assert sol.reached_goal and sol.ret == 1.0 and "fallback" not in sol.stats
    # with the goal out of every successor's reach there is nothing to improve on
    dead = build_graph([model_edges({(0, 0): 1, (1, 0): 2}, {(0, 0): 9.0, (1, 0): 9.0})], 1, 0,
                       np.array([3]))
    sol2 = gpi(dead, objective)
    assert sol2.stats["fallback"] == "transfer" and not sol2.reached_goal
    assert sol2.states.tolist() == [0, 1, 2] and np.isfinite(sol2.ret)


# --- scratch ----------------------------------------------------------------------------------


def trained_terms(g, tasks=("path", "gold"), episodes=300, algorithm="q-learning", keep=None):
    terms = []
    for seed, task in enumerate(tasks):
        config = TabularConfig(algorithm=algorithm, episodes=episodes, seed=seed)
        rec = EdgeRecorder(g.n_states, g.n_actions)
        q = train_tabular(g, g.rewards[task], config, rec)
        b = rec.all_edges(q)
        sel = np.ones(len(b.src), dtype=bool) if keep is None else keep(b)
        meta = TermMeta(model_id=seed + 1, task=task, algorithm=algorithm, gamma=config.gamma,
                        alpha=config.alpha, episodes=config.episodes, seed=config.seed)
        terms.append(ModelEdges(b.src[sel], b.action[sel], b.dst[sel], b.q[sel], b.reward[sel],
                                b.visits[sel], config.gamma, meta))
    return terms


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(), st.integers(0, 2**32 - 1))
def test_scratch_on_the_stored_graph_is_a_valid_path_never_above_exact(p: Problem, seed: int
                                                                       ) -> None:
    meta = TermMeta(algorithm="q-learning", alpha=0.5, episodes=60, seed=seed % 1000)
    graph, objective, _ = with_q(p, seed, meta=meta)
    sol = scratch(graph, objective)
    assert sol.stats["simulator"] == "stored-graph"
    assert len(sol.edges) <= p.horizon
    assert (sol.edges >= 0).all()  # score_path checked that the edges form a path
    if sol.reached_goal:
        assert sol.ret <= exact(graph, objective).ret + 1e-9
    again = scratch(graph, objective)
    assert again.edges.tolist() == sol.edges.tolist() and again.ret == sol.ret


def test_scratch_is_deterministic_given_the_seed_and_uses_the_sources_hyperparameters() -> None:
    g = make_grid(5)
    terms = trained_terms(g, episodes=200, algorithm="sarsa")
    graph = build_graph(terms, g.n_actions, g.start, g.goals)
    objective = Objective((1.0, 1.0), g.goals, g.horizon)
    first, second = scratch(graph, objective), scratch(graph, objective)
    assert first.edges.tolist() == second.edges.tolist() and first.ret == second.ret
    assert first.stats["algorithm"] == "sarsa" and first.stats["episodes"] == 200
    assert first.stats["seed"] == 0 and first.stats["alpha"] == 0.1
    assert first.stats["train_gamma"] == 0.99
    assert first.stats["train_ms"] > 0
    assert first.stats["solve_ms"] >= first.stats["train_ms"]
    assert first.reached_goal and first.ret <= exact(graph, objective).ret
    assert "SARSA" in first.guarantee and "stored graph" in first.guarantee
    # another seed is another training run (and a config read from the first term with one)
    reseeded = [replace(t, meta=replace(t.meta, seed=12345)) for t in terms]
    graph2 = build_graph(reseeded, g.n_actions, g.start, g.goals)
    assert training_config(graph2).seed == 12345
    negative = [replace(t, meta=replace(t.meta, seed=-1)) for t in terms]
    assert training_config(build_graph(negative, g.n_actions, g.start, g.goals)).seed == 2**64 - 1


def test_training_config_defaults() -> None:
    base = {(0, 0): 1}
    graph = build_graph([model_edges(base, {(0, 0): 1.0}, gamma=0.7)], 1, 0, np.array([1]))
    config = training_config(graph)
    assert (config.algorithm, config.alpha, config.gamma, config.episodes, config.seed) == (
        "q-learning", 0.1, 0.7, 1000, 0)


def test_scratch_in_the_real_grid_reaches_the_papers_optimum() -> None:
    """make_grid(4), path + gold, the paper's hyperparameters (α 0.1, γ 0.99, 1000 episodes):
    training in the env's own simulator reaches 3W + 195 = 207 for most seeds."""
    g = make_grid(4)
    graph = build_graph(trained_terms(g, episodes=1000), g.n_actions, g.start, g.goals)
    objective = Objective((1.0, 1.0), g.goals, g.horizon)
    hits = 0
    for seed in range(5):
        seeded = replace(graph, meta=tuple(replace(m, seed=seed) for m in graph.meta))
        sol = scratch(seeded, objective, SolverOptions(env=g))
        assert sol.stats["simulator"] == "env" and sol.reached_goal
        assert sol.states[0] == g.start and sol.states[-1] in g.goals.tolist()
        assert sol.term_returns[0] + sol.term_returns[1] == sol.ret
        assert sol.ret <= 207
        hits += sol.ret == 207
    assert hits >= 3


def test_scratch_in_the_env_can_leave_the_stored_graph() -> None:
    """Only edges out of the first row were stored: the env-trained path uses others (marked
    -1), its rewards read from the env's tables."""
    g = make_grid(4)
    terms = trained_terms(g, episodes=300, keep=lambda b: b.src < 4)
    graph = build_graph(terms, g.n_actions, g.start, g.goals)
    objective = Objective((1.0, 1.0), g.goals, g.horizon)
    with pytest.raises(NoPathError):
        exact(graph, objective)
    sol = scratch(graph, objective, SolverOptions(env=g))
    assert sol.reached_goal and sol.stats["off_graph_steps"] == int((sol.edges < 0).sum()) > 0
    reward = g.composed_reward({"path": 1.0, "gold": 1.0})
    assert sol.ret == sum(reward[s, a] for s, a in zip(sol.states[:-1], sol.actions,
                                                       strict=True))
    # on the stored graph alone it has nowhere to go
    alone = scratch(graph, objective)
    assert alone.stats["simulator"] == "stored-graph" and not alone.reached_goal


def test_scratch_falls_back_to_the_graph_when_the_env_lacks_a_task() -> None:
    g = make_grid(4)
    terms = trained_terms(g, episodes=100)
    terms[1] = replace(terms[1], meta=replace(terms[1].meta, task="not-a-grid-task"))
    graph = build_graph(terms, g.n_actions, g.start, g.goals)
    sol = scratch(graph, Objective((1.0, 1.0), g.goals, g.horizon), SolverOptions(env=g))
    assert sol.stats["simulator"] == "stored-graph"


def test_scratch_refuses_an_unbounded_training_run() -> None:
    base = {(0, 0): 0, (0, 1): 1}  # a self-loop and the goal
    graph = build_graph([model_edges(base, {(0, 0): 1.0, (0, 1): 0.0})], 2, 0, np.array([1]))
    with pytest.raises(SolverLimitError) as info:
        scratch(graph, Objective((1.0,), np.array([1]), horizon=10**9))
    assert info.value.limit == "train-steps"


def test_scratch_from_a_goal_is_the_empty_path() -> None:
    graph = build_graph([model_edges({(0, 0): 1}, {(0, 0): 1.0})], 1, 0, np.array([0, 1]))
    sol = scratch(graph, Objective((1.0,), np.array([0, 1]), horizon=3))
    assert sol.edges.tolist() == [] and sol.reached_goal and sol.ret == 0.0


def test_registry() -> None:
    assert SOLVERS["transfer"] is transfer
    assert SOLVERS["gpi"] is gpi
    assert SOLVERS["scratch"] is scratch
    assert set(SOLVERS) == {"exact", "ex-zero-discount", "ex-nonzero-discount", "greedy-k",
                            "dqn-greedy", "transfer", "gpi", "scratch", "ccs"}
