"""A front past its caps stops within them, whatever its shape (issue 18): the Pareto kernel
counts its work as it spends it and stops before a step that would pass the cap (and at the
deadline, read inside its passes); OLS refuses before a round of exact solves that would pass
it. The two shapes are those that took 11–47 s before their 422: a 41-state cyclic chain with
3 objectives, a 301-state one with 8. What is counted is exact: a front that did ``w`` units
answers under a cap of ``w`` and is refused under ``w − 1``."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.core.graph import Graph
from app.service.config import Settings
from app.solvers import Objective, SolverLimitError, SolverOptions
from app.solvers.fronts.convex import CORNER_WORK, convex_front, first_round_work, oracle_work
from app.solvers.fronts.pareto import CLOCK_EVERY, WORK_PER_VECTOR, least_work, pareto_front
from tests.randgraphs import all_paths, graph_and_objective
from tests.shapes import Shape, cyclic_chain
from tests.solvers.fronts.brute import (
    convex_subset,
    pareto_subset,
    random_front_problem,
    same_sets,
    shape_graph,
)

DEFAULT = SolverOptions().max_front_work

SHAPES = {"chain-41-m3": (3, 40), "chain-301-m8": (8, 300)}
"""The issue's two shapes: objectives, and the chain's length (its states less one)."""


def shape_of(name: str) -> Shape:
    m, length = SHAPES[name]
    return cyclic_chain(np.random.default_rng(0), m, length=length)


def test_the_solvers_default_is_the_servers() -> None:
    assert Settings().max_front_work == DEFAULT


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_a_pareto_front_past_the_cap_stops_within_it(name: str) -> None:
    graph, objective = shape_graph(shape_of(name))
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=DEFAULT)
    exc = info.value
    assert exc.limit == "max_front_work" and exc.extra["cap"] == DEFAULT
    # it stopped at the cap: no more than it, and not long before (a step is at most 2·the
    # candidates of one state, a few thousand units here)
    assert DEFAULT - 10**5 < int(exc.extra["work"]) <= DEFAULT
    assert f"QSTORE_MAX_FRONT_WORK = {DEFAULT}" in str(exc)
    assert "fewer objectives" in str(exc) and "shorter horizon" in str(exc)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_a_convex_front_past_the_cap_is_refused_before_the_round_that_would_pass_it(
        name: str) -> None:
    graph, objective = shape_graph(shape_of(name))
    try:
        front = convex_front(graph, objective, SolverOptions(), max_points=10**6,
                             max_calls=10**6)
    except SolverLimitError as exc:  # the 301-state chain's CCS
        assert exc.limit == "max_front_work" and exc.extra["cap"] == DEFAULT
        assert name == "chain-301-m8"
        # refused before a round of solves that would pass the cap (or after one Qhull call
        # of corner weights did, which is not interrupted: then the problem names them)
        solves = int(exc.extra["oracle_calls"]) * oracle_work(graph, objective)
        last = int(exc.extra.get("corners", 0)) * CORNER_WORK
        assert solves <= int(exc.extra["work"]) - last <= DEFAULT
    else:  # the 41-state chain's CCS fits
        assert name == "chain-41-m3"
        assert 0 < int(front.stats["work"]) <= DEFAULT
        assert int(front.stats["oracle_calls"]) * oracle_work(graph, objective) \
            <= int(front.stats["work"])


def test_a_front_that_fits_is_the_work_it_reports() -> None:
    # the cap binds exactly at the work a front reports: w answers, w − 1 is refused
    graph, objective = shape_graph(cyclic_chain(np.random.default_rng(1), 3, length=8))
    pareto = pareto_front(graph, objective, max_points=10**6, max_work=10**9)
    w = int(pareto.stats["work"])
    again = pareto_front(graph, objective, max_points=10**6, max_work=w)
    assert [p.returns for p in again.points] == [p.returns for p in pareto.points]
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=w - 1)
    assert info.value.limit == "max_front_work" and int(info.value.extra["work"]) <= w - 1

    convex = convex_front(graph, objective, None, max_points=10**6, max_calls=10**6)
    w = int(convex.stats["work"])
    assert convex_front(graph, objective, SolverOptions(max_front_work=w), max_points=10**6,
                        max_calls=10**6).stats["work"] == w
    with pytest.raises(SolverLimitError) as info:
        convex_front(graph, objective, SolverOptions(max_front_work=w - 1), max_points=10**6,
                     max_calls=10**6)
    assert info.value.limit == "max_front_work"


def test_the_stored_vectors_are_capped_by_the_same_setting() -> None:
    # a star of 5 000 goals stores 5 000 vectors before its pass: past a 64th of the cap
    shape_edges = tuple((0, a, a + 1) for a in range(5000))
    rng = np.random.default_rng(2)
    star = Shape("star", 5001, 5000, 0, tuple(range(1, 5001)), 2, shape_edges,
                 tuple(tuple(float(x) for x in rng.integers(-5, 6, 2)) for _ in shape_edges))
    graph, objective = shape_graph(star)
    fits = pareto_front(graph, objective, max_points=10**6, max_work=10**9)
    cap = WORK_PER_VECTOR * (int(fits.stats["vectors_stored"]) - 1)
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=cap)
    assert info.value.limit == "max_front_work"
    assert f"at most {cap // WORK_PER_VECTOR} stored vectors" in str(info.value)


def test_the_deadline_is_read_inside_the_pareto_kernel() -> None:
    graph, objective = shape_graph(shape_of("chain-301-m8"))
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=10**12,
                     deadline=time.monotonic())
    assert info.value.limit == "solver_timeout"
    # the first look at the clock stopped it: one clock period, and the step that crossed it
    assert int(info.value.extra["work"]) <= 2 * CLOCK_EVERY


def test_the_deadline_is_read_between_olss_rounds() -> None:
    graph, objective = shape_graph(shape_of("chain-301-m8"))
    with pytest.raises(SolverLimitError) as info:
        convex_front(graph, objective, SolverOptions(deadline=time.monotonic(),
                                                     max_front_work=10**12),
                     max_points=10**6, max_calls=10**6)
    assert info.value.limit == "solver_timeout"


def test_the_floors_are_the_work_the_first_pass_and_round_do() -> None:
    graph, objective = shape_graph(shape_of("chain-41-m3"))
    floor = least_work(graph.n_states, graph.n_edges)
    with pytest.raises(SolverLimitError) as info:
        pareto_front(graph, objective, max_points=10**6, max_work=floor - 1)
    assert int(info.value.extra["work"]) < floor  # refused within the first pass
    h = int(objective.horizon)
    first = first_round_work(graph.n_terms, graph.n_edges, graph.max_depth, h)
    assert first == graph.n_terms * oracle_work(graph, objective)
    with pytest.raises(SolverLimitError) as info:
        convex_front(graph, objective, SolverOptions(max_front_work=first - 1),
                     max_points=10**6, max_calls=10**6)
    assert info.value.extra["work"] == 0  # before any solve


def _brute(graph: Graph, objective: Objective, paths: list, kind: str) -> bool:
    vectors = [r for _, r in paths]
    if kind == "pareto":
        front = pareto_front(graph, objective, max_points=10**6, max_work=DEFAULT)
        return same_sets([p.returns for p in front.points], pareto_subset(vectors))
    front = convex_front(graph, objective, SolverOptions(), max_points=10**6, max_calls=10**6)
    return same_sets([p.returns for p in front.points], convex_subset(vectors))


@pytest.mark.parametrize("kind", ["pareto", "convex"])
@pytest.mark.parametrize("m", [2, 3, 4])
def test_fronts_that_fit_the_default_cap_equal_brute_force(kind: str, m: int) -> None:
    rng = np.random.default_rng(77 + m)
    checked = 0
    for _ in range(60):
        p = random_front_problem(rng, m, bool(rng.integers(2)))
        paths = all_paths(p)
        if paths:
            graph, objective = graph_and_objective(p)
            assert _brute(graph, objective, paths, kind)
            checked += 1
    assert checked >= 20
