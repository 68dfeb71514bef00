"""The solver registry (app/solvers/registry.py): what the service derives from it, and every
solver's stats against the TypedDict its entry declares."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from app.core.graph import build_graph
from app.envs.kinds.grid.model import make_grid
from app.rl.evaluate import full_graph
from app.service.schemas import ComposeRequest
from app.solvers import NoPathError, Objective, SolverLimitError, SolverOptions
from app.solvers.registry import (
    NEEDS_ENV,
    READS_REWARDS_ONLY,
    REGISTRY,
    REPRODUCED,
    SOLVERS,
    SolverSpec,
)
from tests.randgraphs import random_problem


def test_the_api_names_are_the_registry() -> None:
    for name in REGISTRY:
        assert ComposeRequest(env="e", terms=[], solver=name).solver == name
    with pytest.raises(ValidationError) as refused:
        ComposeRequest(env="e", terms=[], solver="no-such-solver")
    # the 422 a Literal of the registry's names gives, naming them in order
    (error,) = refused.value.errors()
    assert error["type"] == "literal_error"
    assert error["msg"] == "Input should be " + ", ".join(
        repr(n) for n in list(REGISTRY)[:-1]) + f" or {list(REGISTRY)[-1]!r}"
    assert all(SOLVERS[name] is spec.solve for name, spec in REGISTRY.items())
    assert {"scratch", "ex-nonzero-discount"} == NEEDS_ENV
    assert {"exact", "ex-nonzero-discount", "scratch", "ccs"} == READS_REWARDS_ONLY
    assert "scratch" not in REPRODUCED and "ccs" not in REPRODUCED and "exact" in REPRODUCED


def test_the_openapi_enum_is_the_registry() -> None:
    schema = ComposeRequest.model_json_schema()
    assert schema["properties"]["solver"]["enum"] == list(REGISTRY)


@pytest.mark.parametrize("name", sorted(REGISTRY))
@pytest.mark.parametrize("moves", [2, 4])
def test_stats_are_what_the_entry_declares_on_grids(name: str, moves: int) -> None:
    mdp = make_grid(4, moves=moves)
    graph = full_graph(mdp, ["path", "gold", "hazard"])
    spec = REGISTRY[name]
    options = SolverOptions(k=2, env=mdp if spec.needs_env else None, max_candidates=10**7)
    try:
        solution = spec.solve(graph, Objective((1.0, 2.0, 1.0), mdp.goals, mdp.horizon),
                              options)
    except SolverLimitError:  # ex-nonzero-discount refuses cycles
        assert name == "ex-nonzero-discount" and moves == 4
        return
    spec.check_stats(solution.stats)
    assert solution.solver == name


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_stats_are_what_the_entry_declares_on_random_graphs(name: str) -> None:
    rng = np.random.default_rng(7)
    spec = REGISTRY[name]
    checked = 0
    for _ in range(60):
        p = random_problem(rng)
        graph = build_graph(p.model_edges(), p.n_actions, p.start, p.goal_array())
        objective = Objective(p.weights, p.goal_array(), p.horizon, p.gamma)
        try:
            solution = spec.solve(graph, objective, SolverOptions(k=1))
        except (NoPathError, SolverLimitError):
            continue
        spec.check_stats(solution.stats)
        checked += 1
    assert checked >= 10


def test_a_stat_off_the_declared_type_is_caught() -> None:
    spec = REGISTRY["exact"]
    spec.check_stats({"method": "dag", "iterations": 1, "solve_ms": 0.1})
    with pytest.raises(ValidationError):
        spec.check_stats({"method": "dag", "iterations": 1, "solve_ms": 0.1, "extra": 1})
    with pytest.raises(ValidationError):
        spec.check_stats({"method": "dag", "iterations": "1", "solve_ms": 0.1})
    with pytest.raises(ValidationError):
        spec.check_stats({"method": "dag", "solve_ms": 0.1})


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_on_a_stochastic_model_a_solver_answers_a_policy_or_refuses_saying_why(
        name: str) -> None:
    from app.core.graph_stochastic import build_stochastic_graph
    from tests.stochastic_mdps import random_problem as random_stochastic

    spec = REGISTRY[name]
    answered = 0
    for seed in range(40):
        problem = random_stochastic(np.random.default_rng(seed), n_states=6, terms=2)
        graph = build_stochastic_graph(problem.model_edges(), 3, problem.start)
        objective = Objective((1.0, -0.5), np.array(sorted(problem.goals)), 20, 0.9)
        try:
            solution = spec.run(graph, objective, SolverOptions(k=2))
        except NoPathError:
            continue
        except SolverLimitError as exc:
            assert not spec.supports_stochastic and exc.limit == "stochastic"
            assert spec.deterministic_only in str(exc)
            return
        assert spec.supports_stochastic and solution.policy is not None
        spec.check_stats(solution.stats, stochastic=True)
        assert solution.solver == name
        answered += 1
    assert answered > 10
    assert spec.supports_stochastic == (
        name in {"exact", "gpi", "transfer", "greedy-k", "scratch"})


def test_a_stochastic_version_comes_with_its_stats_type_and_only_then() -> None:
    exact_spec = REGISTRY["exact"]
    with pytest.raises(ValueError, match="stats type"):
        SolverSpec("x", exact_spec.solve, reads_q=False, needs_env=False, stats=exact_spec.stats,
                   stochastic=exact_spec.stochastic)
    with pytest.raises(ValueError, match="stats type"):
        SolverSpec("x", exact_spec.solve, reads_q=False, needs_env=False, stats=exact_spec.stats,
                   stochastic_stats=exact_spec.stochastic_stats)
    with pytest.raises(ValueError, match="no version for a stochastic model"):
        REGISTRY["ccs"].check_stats({"method": "ccs"}, stochastic=True)
