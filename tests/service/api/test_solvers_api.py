"""Every solver through ``POST /compose`` on a live server, on grids trained by the worker."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest

from app.envs.kinds.grid.model import make_grid
from app.rl.agents import TabularConfig
from app.sdk.client import Client
from app.sdk.worker import train_and_stream
from app.solvers import SOLVERS
from tests.helpers import Server, assert_problem, unique_name

SIZE = 4
OPTIMUM = 3 * SIZE + 195
NAMES = sorted(SOLVERS)
FIELDS = {"path", "return", "term_returns", "reached_goal", "solver", "guarantee", "stats"}


@pytest.fixture(scope="module")
def api(server: Server) -> Iterator[Client]:
    with Client(server.base_url, retries=0) as c:
        yield c


@pytest.fixture(scope="module")
def grid(api: Client) -> dict[str, Any]:
    """A right/down 4×4 grid under a name of its own, with a path and a gold model."""
    mdp = replace(make_grid(SIZE), name=unique_name("grid4"))
    models = {
        task: train_and_stream(api, mdp, task, TabularConfig(episodes=1000, seed=seed),
                               progress=False)
        for seed, task in enumerate(("path", "gold"))
    }
    return {"env": mdp.name, "path": models["path"]["id"], "gold": models["gold"]["id"]}


@pytest.fixture(scope="module")
def cyclic_grid(api: Client) -> dict[str, Any]:
    """A four-move 4×4 grid: its stored graph has cycles."""
    mdp = replace(make_grid(SIZE, moves=4), name=unique_name("grid4m4"))
    models = {
        task: train_and_stream(api, mdp, task, TabularConfig(episodes=200, seed=seed),
                               progress=False)
        for seed, task in enumerate(("path", "gold"))
    }
    return {"env": mdp.name, "path": models["path"]["id"], "gold": models["gold"]["id"]}


def body(grid: dict[str, Any], solver: str, **extra: Any) -> dict[str, Any]:
    return {"env": grid["env"], "terms": [{"model": grid["path"], "weight": 1.0},
                                          {"model": grid["gold"], "weight": 1.0}],
            "solver": solver, **extra}


def compose(api: Client, request: dict[str, Any]) -> dict[str, Any]:
    response = api.http.post("/compose", json=request)
    assert response.status_code == 200, response.text
    result: dict[str, Any] = response.json()
    return result


@pytest.mark.parametrize("solver", NAMES)
def test_every_solver_answers_with_the_design_fields(api, grid, solver) -> None:
    result = compose(api, body(grid, solver))
    assert set(result) >= FIELDS
    assert result["solver"] == solver
    assert isinstance(result["guarantee"], str) and result["guarantee"]
    path = result["path"]
    assert path and path[0]["state"] == 0 and path[-1]["next_state"] == SIZE * SIZE - 1
    assert all(set(p) >= {"state", "action", "next_state", "reward"} for p in path)
    assert all(p["next_state"] == q["state"] for p, q in itertools.pairwise(path))
    assert result["reached_goal"] is True
    assert result["return"] == pytest.approx(sum(p["reward"] for p in path))
    assert [(t["model"], t["task"]) for t in result["term_returns"]] == [
        (grid["path"], "path"), (grid["gold"], "gold")]
    assert sum(t["return"] for t in result["term_returns"]) == pytest.approx(result["return"])
    stats = result["stats"]
    assert stats["edges"] > 0 and stats["states"] > 0
    assert stats["solve_ms"] >= 0 and stats["total_ms"] >= stats["solve_ms"]
    assert isinstance(stats["solver_stats"], dict)
    assert ("source" in result) and (result["source"] is None) == (solver != "transfer")


def test_exact_and_ex_nonzero_discount_are_at_least_every_other_solver(api, grid) -> None:
    results = {name: compose(api, body(grid, name)) for name in NAMES}
    best = results["exact"]["return"]
    assert best == OPTIMUM  # a 1000-episode worker records every edge of a 4×4 grid
    assert results["ex-nonzero-discount"]["return"] == pytest.approx(best)
    for name, result in results.items():
        assert result["return"] <= best + 1e-9, name
        assert result["return"] <= results["ex-nonzero-discount"]["return"] + 1e-9, name
    assert results["gpi"]["return"] >= results["transfer"]["return"] - 1e-9


def test_greedy_k(api, grid) -> None:
    exact = compose(api, body(grid, "exact"))
    k2 = compose(api, body(grid, "greedy-k", k=2))
    assert k2["return"] == exact["return"] and k2["path"] == exact["path"]
    assert k2["stats"]["k"] == 2 and k2["stats"]["edges_kept"] == k2["stats"]["edges"]
    k1 = compose(api, body(grid, "greedy-k"))
    assert k1["stats"]["k"] == 1 and k1["stats"]["edges_kept"] <= k1["stats"]["edges"]
    assert k1["stats"]["candidates"] >= 1
    assert k1["return"] <= exact["return"]


def test_transfer_names_its_source(api, grid) -> None:
    result = compose(api, body(grid, "transfer"))
    source = result["source"]
    assert (source["model"], source["task"]) in {(grid["path"], "path"), (grid["gold"], "gold")}
    assert source["term"] == [grid["path"], grid["gold"]].index(source["model"])
    assert result["stats"]["solver_stats"]["source_model"] == source["model"]
    assert result["return"] <= compose(api, body(grid, "exact"))["return"]


def test_scratch_trains_in_the_built_in_env(api, grid) -> None:
    result = compose(api, body(grid, "scratch"))
    stats = result["stats"]
    assert stats["train_ms"] > 0 and stats["solve_ms"] >= stats["train_ms"]
    assert stats["solver_stats"]["simulator"] == "env"
    assert stats["solver_stats"]["episodes"] == 1000
    assert grid["env"] in result["guarantee"]
    assert result["return"] <= OPTIMUM
    # seeded: the same answer twice
    assert compose(api, body(grid, "scratch"))["path"] == result["path"]


def test_scratch_on_an_env_that_is_not_built_in_trains_on_the_graph(api) -> None:
    env = unique_name("hand")
    assert api.http.post("/envs", json={"name": env, "n_states": 3, "n_actions": 2,
                                        "goals": [2]}).status_code == 201
    model = api.http.post(f"/envs/{env}/models", json={"task": "a", "algorithm": "external",
                                                       "gamma": 0.9}).json()["id"]
    lines = b'{"src":0,"action":0,"dst":1,"q":0,"reward":1}\n' \
            b'{"src":1,"action":0,"dst":2,"q":0,"reward":1}\n' \
            b'{"src":0,"action":1,"dst":2,"q":0,"reward":0}\n'
    api.post_edges(model, lines)
    api.seal(model)
    result = compose(api, {"env": env, "terms": [{"model": model}], "solver": "scratch"})
    assert result["stats"]["solver_stats"]["simulator"] == "stored-graph"
    assert result["reached_goal"] and result["return"] == 2.0


@pytest.mark.parametrize(
    ("change", "field"),
    [({"solver": "magic"}, "solver"), ({"k": 0}, "k"), ({"k": -3}, "k"),
     ({"max_candidates": 0}, "max_candidates")],
)
def test_bad_solver_options_are_422(api, grid, change, field) -> None:
    request = body(grid, "greedy-k") | change
    problem = assert_problem(api.http.post("/compose", json=request), 422)
    assert problem["errors"][0]["field"] == field


def test_cyclic_graph_with_ex_nonzero_discount_is_a_422_naming_the_limit(api, cyclic_grid
                                                                         ) -> None:
    assert compose(api, body(cyclic_grid, "exact"))["stats"]["is_dag"] is False
    problem = assert_problem(
        api.http.post("/compose", json=body(cyclic_grid, "ex-nonzero-discount")), 422)
    assert isinstance(problem.get("limit"), str) and problem["limit"]
    assert "cycl" in problem["detail"]


@pytest.mark.parametrize("solver", ["greedy-k", "transfer", "gpi", "scratch"])
def test_baselines_answer_on_a_cyclic_grid(api, cyclic_grid, solver) -> None:
    exact = compose(api, body(cyclic_grid, "exact"))
    result = compose(api, body(cyclic_grid, solver, k=4))
    assert len(result["path"]) <= result["horizon"]
    if result["reached_goal"]:
        assert result["return"] <= exact["return"] + 1e-9 or solver == "scratch"


def test_max_candidates_reaches_the_enumerating_solver(api, grid) -> None:
    """Path + gold on the 4×4 grid has 2^(W−1) = 8 optimal staircases, all of which survive
    ex-nonzero-discount's pruning (ties are kept): a budget of 1 is a 422 naming the limit."""
    problem = assert_problem(
        api.http.post("/compose", json=body(grid, "ex-nonzero-discount", max_candidates=1)),
        422, limit="max_candidates")
    assert "max_candidates" in problem["detail"]
    result = compose(api, body(grid, "ex-nonzero-discount", max_candidates=8))
    assert result["stats"]["candidates"] <= 8 and result["return"] == OPTIMUM
