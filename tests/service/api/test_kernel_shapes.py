"""Every compiled kernel, driven through ``POST /compose`` and ``POST /front`` on a live server
(both databases) with shapes at the edges of the tables they index: one state, the start a
goal, no edges, every state a goal, 10⁴ goals and 10⁴ actions from one state (a front of 10⁴
points), a tree of 4 096 goals, chains of 10⁴ steps and chains with cycles, 8 objectives,
stochastic fans of up to 10⁴ successors, state ids just below 2⁶³−1.

Each request answers the right result or a 4xx problem, never a 5xx; every answer agrees with
a plain-Python oracle (:mod:`tests.shapes`, :mod:`tests.randgraphs`,
:mod:`tests.stochastic_mdps`), and on a tree or a star the Pareto front is exactly the leaves'
non-dominated returns. Run with ``NUMBA_BOUNDSCHECK=1`` and a fresh ``NUMBA_CACHE_DIR`` (``make
test-boundscheck``), the server's kernels check every index: a slip is then an IndexError, a
500, which fails here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from app.sdk.client import Client
from tests.conftest import slow_enabled
from tests.helpers import PROBLEM, ndjson, post_edges, unique_name
from tests.randgraphs import Problem, all_paths, problems
from tests.shapes import (
    Shape,
    best_return,
    chain,
    cyclic_chain,
    every_state_a_goal,
    no_edges,
    non_dominated,
    one_state,
    path_returns,
    post_shape,
    random_dag,
    star,
    top_base,
    tree,
)
from tests.solvers.fronts.brute import convex_subset, pareto_subset, same_sets
from tests.stochastic_mdps import Problem as StochasticProblem
from tests.stochastic_mdps import random_problem, reference

DETERMINISTIC_SOLVERS = ("exact", "greedy-k", "ex-zero-discount", "ex-nonzero-discount",
                         "transfer", "gpi", "ccs")
"""The solvers whose work runs in (or scores paths with) compiled kernels; ``scratch`` and
``dqn-greedy`` train or read a network in Python."""
STOCHASTIC_SOLVERS = ("exact", "greedy-k", "transfer", "gpi")


def examples(n: int) -> settings:
    """``n`` examples a test in the normal suite (it stays within a minute on both
    databases), five times as many in the slow one (``make test-all``, CI)."""
    return settings(max_examples=n * (5 if slow_enabled() else 1), deadline=None,
                    suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def http(server) -> Iterator[httpx.Client]:
    """A client of the session's server for the whole module (hypothesis runs many examples
    in one test, and a function-scoped client would be shared by them anyway)."""
    with Client(server.base_url, retries=0) as c:
        c.http.timeout = httpx.Timeout(120.0)
        yield c.http


def answer(http: httpx.Client, path: str, body: dict[str, Any]) -> dict[str, Any] | None:
    """The 200's body, or ``None`` for a 4xx problem; anything else fails."""
    r = http.post(path, json=body)
    if r.status_code == 200:
        out: dict[str, Any] = r.json()
        return out
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:2000])
    assert r.headers["content-type"].split(";")[0] == PROBLEM, r.text[:500]
    assert r.json()["detail"], r.text
    return None


def near(a: float, b: float) -> bool:
    return a == b or abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def check_path(shape: Shape, steps: list[dict[str, Any]], gamma: float = 1.0) -> list[float]:
    """The path is a walk over the shape's edges from the start that ends on entering a goal
    within the horizon; returns its per-objective returns."""
    b = shape.base
    state = shape.start
    ret = [0.0] * shape.m
    assert len(steps) <= shape.horizon
    for t, step in enumerate(steps):
        assert step["state"] == b + state, (step, state)
        d, r = shape.by_key[state, step["action"]]
        assert step["next_state"] == b + d
        ret = [x + gamma**t * y for x, y in zip(ret, r, strict=True)]
        state = d
    assert state in shape.goals
    return ret


def composed(terms: list[dict[str, Any]], weights) -> list[dict[str, Any]]:
    return [{**t, "weight": float(w)} for t, w in zip(terms, weights, strict=True)]


def check_composes(http: httpx.Client, env: str, shape: Shape, terms: list[dict[str, Any]],
                   rng: np.random.Generator) -> None:
    """exact against the oracle (its path checked too), a batch of weight vectors row by row
    against it, and every other solver a 200 no better than exact or a 4xx."""
    weights = rng.integers(-3, 4, (3, shape.m)).astype(float)
    weights[0] = 1.0
    best = [best_return(shape, w) for w in weights]
    one = answer(http, "/compose", {"env": env, "terms": composed(terms, weights[0])})
    if best[0] == -math.inf:
        assert one is None
    else:
        assert one is not None and near(one["return"], best[0]), (one, best[0])
        ret = check_path(shape, one["path"])
        assert near(sum(ret), one["return"])
    batch = answer(http, "/compose", {"env": env, "terms": terms, "weights": weights.tolist()})
    if best[0] == -math.inf:
        assert batch is None
    else:
        assert batch is not None
        for result, want in zip(batch["results"], best, strict=True):
            assert near(result["return"], want), (result["weights"], result["return"], want)
            check_path(shape, result["path"])
    for solver in DETERMINISTIC_SOLVERS[1:]:
        got = answer(http, "/compose", {"env": env, "solver": solver,
                                        "terms": composed(terms, weights[0])})
        if got is not None and got["reached_goal"]:
            assert got["return"] <= best[0] + 1e-9 * max(1.0, abs(best[0])), (solver, got)
            check_path(shape, got["path"])


def check_fronts(http: httpx.Client, env: str, shape: Shape, terms: list[dict[str, Any]],
                 expected: set[tuple[float, ...]] | None) -> None:
    """Pareto: ``expected`` where given (else the points are mutually non-dominated), each
    point's path attaining its returns; convex: each point optimal, by the oracle, at the
    weight it comes with, and on few points exactly the LP's convex coverage set."""
    body = {"env": env, "terms": terms}
    pareto = answer(http, "/front", {**body, "kind": "pareto"})
    if pareto is None:
        assert expected is None or not expected
        return
    got = [tuple(p["returns"]) for p in pareto["points"]]
    assert len(set(got)) == len(got) and non_dominated(got) == set(got)
    if expected is not None:
        assert set(got) == expected, (len(got), len(expected))
    for point in pareto["points"]:
        assert check_path(shape, point["path"]) == list(point["returns"])
    convex = answer(http, "/front", {**body, "kind": "convex"})
    assert convex is not None
    for point in convex["points"]:
        assert near(float(np.dot(point["weight"], point["returns"])),
                    best_return(shape, point["weight"])), point
        assert tuple(point["returns"]) in set(got)
    if expected is not None and len(expected) <= 30:
        assert same_sets([p["returns"] for p in convex["points"]], convex_subset(list(expected)))


def check_shape(http: httpx.Client, shape: Shape, vector: bool, seed: int,
                leaves: bool) -> None:
    """``leaves``: a tree (or star), where the Pareto front is exactly the non-dominated
    returns of the paths to the leaves."""
    env, terms = post_shape(http, shape, vector)
    rng = np.random.default_rng(seed)
    check_composes(http, env, shape, terms, rng)
    if shape.m >= 2:
        paths = path_returns(shape) if leaves or shape.n_states <= 60 else None
        check_fronts(http, env, shape, terms, None if paths is None else non_dominated(paths))


SEEDS = st.integers(0, 2**32 - 1)


def bases(shape: Shape) -> st.SearchStrategy[int]:
    """Local ids as they are, or moved up as far as the env may go (ids just below 2⁶³−1
    with one action)."""
    return st.sampled_from([0, top_base(shape.n_states, shape.n_actions)])


SMALL: dict[str, tuple[Callable[[np.random.Generator, int], Shape], list[int]]] = {
    "one-state": (one_state, [1, 2, 8]), "no-edges": (no_edges, [1, 2, 8]),
    "every-state-a-goal": (every_state_a_goal, [1, 2, 8]),
    "random-dag": (random_dag, [1, 2, 3, 8]), "tree-3x3": (lambda rng, m: tree(rng, m, 3, 3),
                                                          [2, 3, 8]),
    # on cycles a front over 3 or more objectives grows to the work cap: a 422 within ~1 s
    "cyclic-chain": (cyclic_chain, [1, 2, 3, 8]),
}
"""Each shape and the numbers of objectives it is drawn with."""


@pytest.mark.parametrize("name", sorted(SMALL))
@examples(2)
@given(data=st.data(), seed=SEEDS, vector=st.booleans())
def test_small_shapes_answer_the_oracles(http, name, data, seed, vector) -> None:
    build, ms = SMALL[name]
    shape = build(np.random.default_rng(seed), data.draw(st.sampled_from(ms)))
    shape = shape.at(data.draw(bases(shape)))
    check_shape(http, shape, vector, seed, leaves=name.startswith("tree"))


LARGE: dict[str, Callable[[np.random.Generator, int], Shape]] = {
    "star-10^4": star, "tree-8x4": tree, "chain-10^4": chain,
}


@pytest.mark.parametrize("name", sorted(LARGE))
@examples(1)
@given(data=st.data(), seed=SEEDS, vector=st.booleans())
def test_large_shapes_answer_the_oracles(http, name, data, seed, vector) -> None:
    # the solvers that read q (a scalar model's) score a 10⁴-step path in Python, seconds
    vector = vector or name == "chain-10^4"
    # a star's and a tree's leaves are its goals: a front of 10⁴ points and one over 4 096
    # goals (past the Pareto table's first 1 024 entries); a chain of exactly the horizon
    shape = LARGE[name](np.random.default_rng(seed), 2)
    shape = shape.at(data.draw(bases(shape)))
    check_shape(http, shape, vector, seed, leaves=name != "chain-10^4")


def test_a_chain_one_step_longer_than_the_horizon_is_a_422(http) -> None:
    shape = chain(np.random.default_rng(0), 1)
    env, terms = post_shape(http, shape, vector=True)
    # 9 999 steps left × 10⁴ states is past exact's table of best edges; 100 is no path
    r = http.post("/compose", json={"env": env, "terms": terms, "horizon": shape.horizon - 1})
    assert r.status_code == 422 and "a DAG with a path longer than the horizon" in r.text
    assert http.post("/compose", json={"env": env, "terms": terms, "horizon": 100}
                     ).json()["reason"] == "no-path"
    for horizon in (shape.horizon - 1, 100):
        assert answer(http, "/front", {"env": env, "terms": terms * 2, "kind": "pareto",
                                       "horizon": horizon}) is None


def test_eight_objectives_on_a_star_of_many_actions(http) -> None:
    shape = star(np.random.default_rng(3), 8, leaves=40)
    shape = shape.at(top_base(shape.n_states, shape.n_actions))
    check_shape(http, shape, vector=True, seed=3, leaves=True)


def test_ten_thousand_weight_vectors_in_one_batch(http) -> None:
    shape = random_dag(np.random.default_rng(7), 2)
    env, terms = post_shape(http, shape, vector=True)
    paths = np.asarray(path_returns(shape))
    weights = np.random.default_rng(8).integers(-5, 6, (10_000, 2)).astype(float)
    # ccs answers non-negative weights only, with exact's optimum (the CCS holds it)
    for solver, w in (("exact", weights), ("ccs", np.abs(weights))):
        batch = answer(http, "/compose", {"env": env, "terms": terms, "solver": solver,
                                          "weights": w.tolist()})
        assert batch is not None
        got = np.array([r["return"] for r in batch["results"]])
        assert np.allclose(got, (w @ paths.T).max(axis=1), rtol=1e-9, atol=1e-9), solver


# -- small random graphs: every solver against brute force ------------------------------------


def post_problem(http: httpx.Client, p: Problem, base: int, rewards: bool = True
                 ) -> tuple[str, list[int]]:
    """The problem's env and one model a term; ``rewards=False``: q only (the term's reward
    as q), so that the server recovers rewards from q and bounds them from the visits."""
    env = unique_name("rand")
    labels = [*p.states, *p.goals]
    r = http.post("/envs", json={"name": env, "n_states": base + max(labels) + 1,
                                 "n_actions": p.n_actions, "start": base + p.start,
                                 "goals": [base + g for g in p.goals], "horizon": p.horizon})
    assert r.status_code == 201, r.text
    ids = []
    for edges in p.term_edges:
        created = http.post(f"/envs/{env}/models",
                            json={"task": "t", "algorithm": "external", "gamma": 0.9})
        model = int(created.json()["id"])
        lines = ({"src": base + s, "action": a, "dst": base + p.base[s, a], "q": r,
                  **({"reward": r} if rewards else {})} for (s, a), r in sorted(edges.items()))
        assert post_edges(http, model, ndjson(lines)).status_code == 200
        assert http.post(f"/models/{model}/seal").status_code == 200
        ids.append(model)
    return env, ids


@examples(4)
@given(p=problems(), high=st.booleans())
def test_random_graphs_every_entry_point_agrees_with_brute_force(http, p, high) -> None:
    assume(p.horizon >= 1)  # an env's horizon is at least 1
    base = top_base(1000, p.n_actions) if high else 0
    env, ids = post_problem(http, p, base)
    paths = all_paths(p)
    best = max((sum(w * x for w, x in zip(p.weights, r, strict=True)) for _, r in paths),
               default=-math.inf)
    body = {"env": env, "gamma": p.gamma,
            "terms": [{"model": i, "weight": w} for i, w in zip(ids, p.weights, strict=True)]}
    for solver in DETERMINISTIC_SOLVERS:
        got = answer(http, "/compose", {**body, "solver": solver})
        if solver == "exact":
            assert (got is None) == (not paths), (got, paths)
            if got is not None and paths:
                assert near(got["return"], best), (got["return"], best)
        if got is not None and got["reached_goal"] and paths:
            assert got["return"] <= best + 1e-9 * max(1.0, abs(best)), solver
    weights = [list(p.weights), [1.0] * len(ids), [-1.0] * len(ids)]
    batch = answer(http, "/compose", {**body, "terms": [{"model": i} for i in ids],
                                      "weights": weights})
    assert (batch is None) == (not paths)
    if batch is not None:
        for w, result in zip(weights, batch["results"], strict=True):
            want = max(sum(a * x for a, x in zip(w, r, strict=True)) for _, r in paths)
            assert near(result["return"], want)
    if len(ids) < 2:
        return
    for kind, subset in (("pareto", pareto_subset), ("convex", convex_subset)):
        front = answer(http, "/front", {"env": env, "gamma": p.gamma, "kind": kind,
                                        "terms": [{"model": i} for i in ids]})
        if not paths:
            assert front is None
            continue
        assert front is not None
        assert same_sets([pt["returns"] for pt in front["points"]],
                         subset([r for _, r in paths])), kind


@examples(3)
@given(p=problems(dag=True), high=st.booleans())
def test_rewards_recovered_from_q_every_solver_at_most_exact(http, p, high) -> None:
    # ex-nonzero-discount then bounds the rewards from q and the visits (MinItr/MaxItr):
    # stats.solver_stats.bounds "inferred-from-q" on most draws
    assume(p.horizon >= 1)
    env, ids = post_problem(http, p, top_base(1000, p.n_actions) if high else 0, rewards=False)
    body = {"env": env, "gamma": p.gamma,
            "terms": [{"model": i, "weight": w} for i, w in zip(ids, p.weights, strict=True)]}
    exact = answer(http, "/compose", body)
    for solver in DETERMINISTIC_SOLVERS[1:]:
        got = answer(http, "/compose", {**body, "solver": solver})
        if got is None or not got["reached_goal"]:
            continue
        assert exact is not None
        assert got["return"] <= exact["return"] + 1e-9 * max(1.0, abs(exact["return"]))


# -- stochastic models ----------------------------------------------------------------------


def post_stochastic(http: httpx.Client, p: StochasticProblem, horizon: int, base: int
                    ) -> tuple[str, list[int]]:
    env = unique_name("slip")
    r = http.post("/envs", json={
        "name": env, "n_states": base + max(p.states) + 1, "n_actions": p.n_actions,
        "start": base + p.start, "goals": [base + g for g in sorted(p.goals)],
        "horizon": horizon, "dynamics": "stochastic"})
    assert r.status_code == 201, r.text
    ids = []
    for i, (counts, rewards) in enumerate(zip(p.counts, p.rewards, strict=True)):
        created = http.post(f"/envs/{env}/models",
                            json={"task": f"t{i}", "algorithm": "external", "gamma": 0.9})
        model = int(created.json()["id"])
        q = p.q[i] if p.q else {}
        lines = ({"src": base + s, "action": a, "dst": base + d, "reward": rewards[s, a, d],
                  "visits": n, **({"q": q[s, a]} if (s, a) in q else {})}
                 for (s, a), succ in sorted(counts.items()) for d, n in succ.items())
        posted = post_edges(http, model, ndjson(lines))
        assert posted.status_code == 200, posted.text
        assert http.post(f"/models/{model}/seal").status_code == 200
        ids.append(model)
    return env, ids


def fan(rng: np.random.Generator, successors: int, n_actions: int = 3, terms: int = 2,
        two_levels: bool = False) -> StochasticProblem:
    """From the start, each action to ``successors`` outcomes (counts drawn), every outcome a
    goal, or (``two_levels``) a state with one action on to the one goal."""
    outcomes = list(range(1, successors + 1))
    goal = successors + 1
    counts_1: dict[tuple[int, int], dict[int, int]] = {}
    for a in range(n_actions):
        picked = rng.choice(outcomes, size=min(successors, max(1, successors - a)),
                            replace=False)
        counts_1[0, a] = {int(d): int(rng.integers(1, 5)) for d in picked}
    if two_levels:
        for d in outcomes:
            counts_1[d, 0] = {goal: 1}
    counts = tuple(dict(counts_1) for _ in range(terms))
    rewards = tuple({(s, a, d): float(rng.integers(-3, 4)) for (s, a), succ in counts_1.items()
                     for d in succ} for _ in range(terms))
    q = tuple({key: float(rng.integers(-3, 4)) for key in counts_1} for _ in range(terms))
    goals = (goal,) if two_levels else tuple(outcomes)
    return StochasticProblem(n_actions, tuple(range(goal + 1)), counts, rewards, 0, goals, q)


def check_stochastic(http: httpx.Client, p: StochasticProblem, horizon: int, base: int,
                     weights: list[float]) -> None:
    env, ids = post_stochastic(http, p, horizon, base)
    ref = reference(p, weights, 1.0, horizon)
    terms = [{"model": i, "weight": w} for i, w in zip(ids, weights, strict=True)]
    for solver in STOCHASTIC_SOLVERS:
        got = answer(http, "/compose", {"env": env, "terms": terms, "solver": solver, "k": 3})
        if solver == "exact":
            assert (got is None) == (ref.value == -math.inf), (got, ref.value)
            if got is not None:
                assert near(got["expected_return"], ref.value), (got["expected_return"], ref)
        if got is not None and ref.value > -math.inf:
            assert got["expected_return"] <= ref.value + 1e-9 * max(1.0, abs(ref.value))
    for kind in ("pareto", "convex"):
        front = answer(http, "/front", {"env": env, "kind": kind,
                                        "terms": [{"model": i} for i in ids]})
        if front is None:
            continue
        for point in front["points"]:
            w = point["weight"] or weights
            value = float(np.dot(w, point["returns"]))
            best = reference(p, list(w), 1.0, horizon).value
            assert value <= best + 1e-9 * max(1.0, abs(best))
            if kind == "convex":
                assert near(value, best), (point, best)


@examples(4)
@given(seed=SEEDS, high=st.booleans(), dag=st.booleans(), horizon=st.integers(1, 8))
def test_random_stochastic_models_answer_value_iteration(http, seed, high, dag,
                                                        horizon) -> None:
    p = random_problem(np.random.default_rng(seed), n_states=6, terms=2, dag=dag)
    base = top_base(1000, p.n_actions) if high else 0
    check_stochastic(http, p, horizon, base, [1.0, -0.5])


@pytest.mark.parametrize(("successors", "two_levels"), [(1, False), (300, True),
                                                        (2_000, False)])
@examples(1)
@given(seed=SEEDS, high=st.booleans())
def test_stochastic_fans_of_many_successors(http, successors, two_levels, seed, high) -> None:
    p = fan(np.random.default_rng(seed), successors, two_levels=two_levels)
    base = top_base(successors + 2, p.n_actions) if high else 0
    check_stochastic(http, p, 3, base, [1.0, 0.5])
