"""dqn-greedy (app/solvers/dqn_greedy.py), the paper's DQN Greedy, and the compose guarantee's
note for DQN models. Neither needs the extra ``deep``: a DQN model is edges like any other.

dqn-greedy is greedy-k with k = 1 under its own name and guarantee: the property test checks
that on random graphs; the hand-made graphs show it splicing two policies (beating both) and
missing the optimum (claiming nothing).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.graph import TermMeta, build_graph
from app.service.schemas import ComposeRequest
from app.solvers import (
    SOLVERS,
    Objective,
    SolverOptions,
    dqn_greedy,
    dqn_note,
    exact,
    greedy_k,
)
from app.solvers.registry import READS_REWARDS_ONLY
from app.solvers.transfer import source_rollouts
from tests.helpers import unique_name
from tests.randgraphs import Problem, model_edges, outcome, problems, with_q

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DQN = TermMeta(algorithm="dqn")


@SETTINGS
@given(problems(), st.integers(0, 2**32 - 1))
def test_it_is_greedy_k_with_k_1(p: Problem, seed: int) -> None:
    graph, objective, _ = with_q(p, seed)
    ref = outcome(greedy_k, graph, objective, SolverOptions(k=1))
    # whatever k the request carries: DQN Greedy keeps one action per term
    sol = outcome(dqn_greedy, graph, objective, SolverOptions(k=3))
    assert (sol is None) == (ref is None)
    if sol is not None and ref is not None:
        assert sol.edges.tolist() == ref.edges.tolist() and sol.ret == ref.ret
        assert sol.solver == "dqn-greedy" and sol.guarantee.startswith("none")
        assert sol.stats["k"] == 1
        best = outcome(exact, graph, objective)
        assert best is not None and sol.ret <= best.ret + 1e-9


# 0 -a0-> 1, 0 -a1-> 2 (goal), 1 -a0-> 2, 1 -a1-> 2
BASE = {(0, 0): 1, (0, 1): 2, (1, 0): 2, (1, 1): 2}
GOALS = np.array([2])


def graph_of(rewards_a, q_a, rewards_b, q_b):
    terms = [replace(model_edges(BASE, rewards_a, q=q_a), meta=DQN),
             replace(model_edges(BASE, rewards_b, q=q_b), meta=DQN)]
    return build_graph(terms, 2, 0, GOALS)


def test_it_splices_the_policies_at_shared_states() -> None:
    """Network A's greedy action is a0 everywhere, B's a1: following either alone earns 1 or
    2; switching from A to B at state 1 earns 6, the optimum."""
    rc = {(0, 0): 1.0, (0, 1): 2.0, (1, 0): 0.0, (1, 1): 5.0}
    graph = graph_of(rc, {(0, 0): 1.0, (0, 1): 0.0, (1, 0): 1.0, (1, 1): 0.0},
                     dict.fromkeys(BASE, 0.0), {(0, 0): 0.0, (0, 1): 1.0, (1, 0): 0.0,
                                                (1, 1): 1.0})
    objective = Objective((1.0, 1.0), GOALS, horizon=5)
    assert [r.ret for r in source_rollouts(graph, objective)] == [1.0, 2.0]
    sol = dqn_greedy(graph, objective)
    assert sol.actions.tolist() == [0, 1] and sol.ret == 6.0 == exact(graph, objective).ret
    assert sol.stats["edges_kept"] == 4


def test_it_can_miss_the_optimum_and_claims_nothing() -> None:
    """Both networks prefer a0 at state 1, where a1 pays 5 on the composed reward."""
    rewards_a = {(0, 0): 1.0, (0, 1): 0.0, (1, 0): 1.0, (1, 1): 0.0}
    rewards_b = {(0, 0): 0.0, (0, 1): 0.0, (1, 0): 0.0, (1, 1): 5.0}
    q_a = {(0, 0): 2.0, (0, 1): 0.0, (1, 0): 1.0, (1, 1): 0.0}
    q_b = {(0, 0): 1.0, (0, 1): 0.0, (1, 0): 3.0, (1, 1): 0.0}  # a wrong estimate of b
    graph = graph_of(rewards_a, q_a, rewards_b, q_b)
    objective = Objective((1.0, 1.0), GOALS, horizon=5)
    sol = dqn_greedy(graph, objective)
    assert sol.actions.tolist() == [0, 0] and sol.ret == 2.0
    assert exact(graph, objective).ret == 6.0
    assert sol.guarantee.startswith("none") and "may miss the optimum" in sol.guarantee


def test_registry_and_schema() -> None:
    assert SOLVERS["dqn-greedy"] is dqn_greedy
    solvers = ComposeRequest.model_json_schema()["properties"]["solver"]["enum"]
    assert "dqn-greedy" in solvers
    assert set(solvers) == set(SOLVERS)


# --- the compose guarantee's note ------------------------------------------------------------


def note_graph(metas, recovered=False):
    rewards = {(0, 0): 1.0, (0, 1): 2.0, (1, 0): 0.0, (1, 1): 5.0}
    terms = []
    for meta in metas:
        t = replace(model_edges(BASE, rewards, q=dict.fromkeys(BASE, 1.0)), meta=meta)
        if recovered:
            t = replace(t, reward=np.full(len(t), np.nan))
        terms.append(t)
    return build_graph(terms, 2, 0, GOALS)


def test_no_note_without_dqn_models() -> None:
    graph = note_graph([TermMeta(model_id=1, algorithm="q-learning"), TermMeta(model_id=2)])
    assert all(dqn_note(graph, s) == "" for s in SOLVERS)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_the_note_names_the_dqn_models_and_what_is_claimed(solver) -> None:
    graph = note_graph([TermMeta(model_id=7, algorithm="dqn"),
                        TermMeta(model_id=8, algorithm="q-learning")])
    note = dqn_note(graph, solver)
    assert "model 7 is a DQN model" in note and "model 8" not in note
    if solver in READS_REWARDS_ONLY:
        assert "reads only the stored rewards" in note and "holds over the stored graph" in note
    else:
        assert note.startswith("; no optimality is claimed") and "reads its q" in note


def test_rewards_recovered_from_a_networks_q_void_every_claim() -> None:
    graph = note_graph([TermMeta(model_id=3, algorithm="dqn"),
                        TermMeta(model_id=4, algorithm="dqn")], recovered=True)
    for solver in ("exact", "ex-nonzero-discount", "dqn-greedy"):
        note = dqn_note(graph, solver)
        assert "no optimality is claimed" in note and "model 3, model 4 are DQN models" in note
        assert "recovered" in note


def test_compose_of_uploaded_dqn_models_says_so(client) -> None:
    """Two models registered as ``dqn`` (edges uploaded by hand): the response's guarantee
    carries the note, for dqn-greedy and for exact."""
    env = unique_name("dqnhand")
    assert client.http.post("/envs", json={"name": env, "n_states": 3, "n_actions": 2,
                                           "goals": [2]}).status_code == 201
    ids = []
    rewards = [{(0, 0): 1.0, (0, 1): 2.0, (1, 0): 0.0, (1, 1): 5.0}, dict.fromkeys(BASE, 0.0)]
    qs = [{(0, 0): 1.0, (0, 1): 0.0, (1, 0): 1.0, (1, 1): 0.0},
          {(0, 0): 0.0, (0, 1): 1.0, (1, 0): 0.0, (1, 1): 1.0}]
    for task, r, q in zip(("a", "b"), rewards, qs, strict=True):
        model = client.http.post(f"/envs/{env}/models", json={
            "task": task, "algorithm": "dqn", "gamma": 0.99, "alpha": 0.001, "seed": 0}).json()
        lines = "".join(
            f'{{"src":{s},"action":{a},"dst":{BASE[(s, a)]},"q":{q[(s, a)]},'
            f'"reward":{r[(s, a)]},"visits":3}}\n' for s, a in sorted(BASE))
        client.post_edges(model["id"], lines.encode())
        client.seal(model["id"])
        ids.append(model["id"])
    terms = [{"model": i, "weight": 1.0} for i in ids]
    greedy = client.compose({"env": env, "terms": terms, "solver": "dqn-greedy"})
    assert greedy["solver"] == "dqn-greedy" and greedy["return"] == 6.0
    assert greedy["guarantee"].startswith("none")
    assert f"model {ids[0]}, model {ids[1]} are DQN models" in greedy["guarantee"]
    assert "no optimality is claimed" in greedy["guarantee"]
    best = client.compose({"env": env, "terms": terms, "solver": "exact"})
    assert best["return"] == 6.0
    assert "DQN models: exact reads only the stored rewards" in best["guarantee"]
    zero = client.compose({"env": env, "terms": terms, "solver": "ex-zero-discount"})
    assert "no optimality is claimed" in zero["guarantee"]
