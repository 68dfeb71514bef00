"""The stochastic graph build (app/core/graph_stochastic.py) against its rules written plainly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.graph import Graph, ModelEdges, TermMeta, build_graph
from app.core.graph_stochastic import (
    RewardsNeededError,
    StochasticGraph,
    build_any_graph,
    build_stochastic_graph,
)
from tests.stochastic_mdps import Problem, kept_model, mean_rewards, random_problem


def reachable(problem: Problem, p: dict) -> set[int]:
    seen, stack = {problem.start}, [problem.start]
    while stack:
        s = stack.pop()
        for (src, _), succ in p.items():
            if src == s:
                for d in succ:
                    if d not in seen:
                        seen.add(d)
                        stack.append(d)
    return seen


def as_model(graph: StochasticGraph) -> tuple[dict, dict, dict]:
    """``(s, a) -> {s': p}``, ``(s, a) -> n(s, a)`` and ``(s, a) -> per-term mean rewards``."""
    p, n, r = {}, {}, {}
    for s in range(graph.n_states):
        for c in range(graph.indptr[s], graph.indptr[s + 1]):
            key = (int(graph.states[s]), int(graph.action[c]))
            n[key] = int(graph.visits[c])
            r[key] = tuple(graph.reward[:, c].tolist())
            p[key] = {}
            for o in range(graph.outptr[c], graph.outptr[c + 1]):
                d = int(graph.states[graph.dst[o]])
                p[key][d] = float(graph.prob[o])
    return p, n, r


@pytest.mark.parametrize("seed", range(60))
def test_build_keeps_the_common_choices_pooled_with_mean_rewards_and_reachable(seed: int) -> None:
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n_states=int(rng.integers(2, 9)),
                             n_actions=int(rng.integers(1, 4)), terms=int(rng.integers(1, 4)),
                             dag=seed % 3 == 0)
    shuffle = rng if seed % 2 else None  # unsorted terms are sorted first
    graph = build_stochastic_graph(problem.model_edges(shuffle), problem.n_actions,
                                   problem.start)
    p_all, n_all = kept_model(problem)
    means = mean_rewards(problem)
    keep = reachable(problem, p_all)
    want_p = {k: v for k, v in p_all.items() if k[0] in keep}
    p, n, r = as_model(graph)
    assert p.keys() == want_p.keys()
    for key, succ in want_p.items():
        assert p[key].keys() == succ.keys()
        assert all(abs(p[key][d] - succ[d]) <= 1e-15 for d in succ)
        assert n[key] == n_all[key]
        d = next(iter(succ))  # R̂_i(s, a) is the same on every successor
        assert r[key] == pytest.approx(tuple(t[(*key, d)] for t in means), rel=1e-12,
                                       abs=1e-15)
    assert set(graph.states.tolist()) == keep
    assert int(graph.states[graph.start]) == problem.start
    union = set().union(*problem.counts)
    common = set(problem.counts[0]).intersection(*problem.counts[1:])
    stats = graph.stats
    assert stats.conflicts == 0  # every common (s, a) is kept, whatever its successors
    assert stats.left_out == len(union) - len(common)
    assert stats.unreachable == len(p_all) - len(want_p)
    assert stats.edges_per_term == tuple(sum(len(v) for v in c.values())
                                         for c in problem.counts)
    if graph.is_dag:
        assert graph.topo is not None
        rank = np.empty(graph.n_states, dtype=np.int64)
        rank[graph.topo] = np.arange(graph.n_states)
        for c in range(graph.n_choices):
            s = int(graph.src_of(np.array([c]))[0])
            for o in range(graph.outptr[c], graph.outptr[c + 1]):
                assert rank[graph.dst[o]] < rank[s]


def test_a_model_composed_twice_is_counted_once() -> None:
    counts = {(0, 0): {1: 3, 2: 1}}
    rewards = {(0, 0, 1): 1.0, (0, 0, 2): 2.0}
    problem = Problem(1, (0, 1, 2), (counts,), (rewards,), 0, (1, 2))
    edges = problem.model_edges()[0]
    vector = replace(edges, reward=np.vstack([edges.reward, -edges.reward]),
                     components=("a", "b"))
    graph = build_stochastic_graph([vector.component("a"), vector.component("b")], 1, 0)
    assert graph.visits.tolist() == [4] and graph.prob.tolist() == [0.75, 0.25]
    assert graph.reward.tolist() == [[1.25], [-1.25]]  # (3·1 + 1·2) / 4
    other = replace(edges, visits=edges.visits.copy())  # another model: its counts pooled
    two = build_stochastic_graph([edges, other], 1, 0)
    assert two.visits.tolist() == [8] and two.prob.tolist() == [0.75, 0.25]
    ids = [replace(e, meta=TermMeta(model_id=7)) for e in (edges, other)]
    assert build_stochastic_graph(ids, 1, 0).visits.tolist() == [4]  # one model, by its id


def test_q_of_a_choice_is_its_visit_weighted_mean() -> None:
    counts = {(0, 0): {1: 3, 2: 1}}
    problem = Problem(1, (0, 1, 2), (counts,), ({(0, 0, 1): 1.0, (0, 0, 2): 2.0},), 0, (1,))
    edges = replace(problem.model_edges()[0], q=np.array([4.0, 8.0]))
    graph = build_stochastic_graph([edges], 1, 0)
    assert graph.q.tolist() == [[5.0]]


def test_missing_rewards_are_refused_not_recovered() -> None:
    problem = Problem(1, (0, 1), ({(0, 0): {1: 1}},), ({(0, 0, 1): 1.0},), 0, (1,))
    edges = replace(problem.model_edges()[0], reward=np.array([np.nan]), q=np.array([1.0]))
    with pytest.raises(RewardsNeededError, match="stores no reward on 1 edges"):
        build_stochastic_graph([edges], 1, 0)


def test_large_ids_and_dispatch() -> None:
    base = 2**40
    counts = {(base, 0): {base + 1: 2, base + 7: 1}, (base + 1, 1): {base: 1}}
    rewards = {(base, 0, base + 1): 1.0, (base, 0, base + 7): 0.0, (base + 1, 1, base): 3.0}
    problem = Problem(2, (base, base + 1, base + 7), (counts,), (rewards,), base, (base + 7,))
    edges = problem.model_edges()
    graph = build_any_graph(edges, 2, base, np.array([base + 7]))
    assert isinstance(graph, StochasticGraph) and not graph.is_dag
    assert graph.states.tolist() == [base, base + 1, base + 7]
    deterministic = [replace(e, stochastic=False) for e in edges]
    with pytest.raises(ValueError, match="twice"):
        build_graph(deterministic, 2, base, np.array([base + 7]))
    with pytest.raises(ValueError, match="stochastic"):
        build_graph(edges, 2, base, np.array([base + 7]))
    with pytest.raises(ValueError, match="all stochastic or none"):
        build_any_graph([edges[0], deterministic[0]], 2, base, np.array([base + 7]))
    one = ModelEdges(np.array([0]), np.array([0]), np.array([1]), np.array([0.0]),
                     np.array([1.0]), np.array([1]), 1.0)
    assert isinstance(build_any_graph([one], 1, 0, np.array([1])), Graph)


def test_terms_with_different_successors_pool_the_union_and_keep_their_mean_rewards() -> None:
    counts = ({(0, 0): {1: 3, 2: 1}}, {(0, 0): {1: 2, 3: 2}})
    rewards = ({(0, 0, 1): 1.0, (0, 0, 2): 5.0}, {(0, 0, 1): -1.0, (0, 0, 3): 3.0})
    problem = Problem(1, (0, 1, 2, 3), counts, rewards, 0, (1, 2, 3))
    graph = build_stochastic_graph(problem.model_edges(), 1, 0)
    assert graph.states.tolist() == [0, 1, 2, 3] and graph.visits.tolist() == [8]
    assert graph.prob.tolist() == [5 / 8, 1 / 8, 2 / 8]
    # each term's own mean over what it saw: (3·1 + 1·5) / 4 and (2·(−1) + 2·3) / 4
    assert graph.reward.tolist() == [[2.0], [1.0]]
    assert graph.stats.conflicts == 0 and graph.stats.left_out == 0
