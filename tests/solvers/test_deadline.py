"""The solvers' time budget (``SolverOptions.deadline``): ex-nonzero-discount's enumeration
looks at the clock inside its compiled loop (without the GIL), scratch after every training
episode."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
from numba import NumbaWarning, njit

from app.core.graph import ModelEdges, build_graph
from app.solvers import SOLVERS
from app.solvers.clock import monotonic
from app.solvers.common import Objective, SolverLimitError, SolverOptions, SolverTimeout
from app.solvers.nonzero_discount import (
    CLOCK_EVERY,
    _enumerate,
    analyse,
    ex_nonzero_discount,
)

LAYERS = 15
"""A ladder of 15 steps with two parallel moves each: 2^15 paths, all of one return."""


def ladder(layers: int = LAYERS):
    src = np.repeat(np.arange(layers, dtype=np.int64), 2)
    action = np.tile(np.array([0, 1], dtype=np.int64), layers)
    edges = ModelEdges(src=src, action=action, dst=src + 1, q=np.zeros(2 * layers),
                       reward=np.ones(2 * layers), visits=np.ones(2 * layers, dtype=np.int64),
                       gamma=1.0)
    return build_graph([edges], 2, 0, np.array([layers]))


def objective(layers: int = LAYERS) -> Objective:
    return Objective(weights=(1.0,), goals=np.array([layers]), horizon=layers + 1)


def test_the_enumeration_stops_at_the_deadline():
    graph, obj = ladder(), objective()
    goal = obj.goal_mask(graph)
    rc = graph.composed_reward(obj.weights)
    analysis = analyse(graph, obj, rc=rc, goal=goal)
    assert analysis.survivors == 2**LAYERS
    args = (graph.indptr, graph.dst, rc, goal, 1.0, graph.start, analysis.keep, analysis.counts,
            analysis.depth_cap, analysis.layered)
    assert 2**LAYERS > CLOCK_EVERY  # the walk looks at the clock on the way
    _, best, found = _enumerate(*args, np.inf)
    assert (found, best) == (2**LAYERS, float(LAYERS))
    _, _, found = _enumerate(*args, -1.0)  # a deadline long gone
    assert found == -1
    _, _, found = _enumerate(*args, 0.0)  # one that ends as the walk starts
    assert found == -1
    _, _, found = _enumerate(*args, 3600.0)
    assert found == 2**LAYERS


def test_the_enumeration_compiles_without_an_object_mode_block():
    """An ``objmode`` clock would take the GIL back at every look; numba says so when it
    compiles one inside a ``nogil`` kernel."""
    fresh = njit(nogil=True)(_enumerate.py_func)
    graph, obj = ladder(3), objective(3)
    goal = obj.goal_mask(graph)
    rc = graph.composed_reward(obj.weights)
    analysis = analyse(graph, obj, rc=rc, goal=goal)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NumbaWarning)
        _, best, found = fresh(graph.indptr, graph.dst, rc, goal, 1.0, graph.start,
                               analysis.keep, analysis.counts, analysis.depth_cap,
                               analysis.layered, 3600.0)
    assert (found, best) == (2**3, 3.0)


@njit(nogil=True)
def _clock_span(seconds: float) -> tuple[float, float]:
    """The kernel clock before and after spinning on it for ``seconds``."""
    t0 = monotonic()
    t1 = t0
    while t1 - t0 < seconds:
        t1 = monotonic()
    return t0, t1


def test_the_kernel_clock_keeps_time_with_time_monotonic():
    before = time.monotonic()
    t0, t1 = _clock_span(0.05)
    elapsed = time.monotonic() - before
    assert 0.05 <= t1 - t0 <= elapsed


def test_ex_nonzero_discount_past_its_deadline():
    graph, obj = ladder(), objective()
    options = SolverOptions(max_candidates=10**6, deadline=time.monotonic() - 1.0)
    with pytest.raises(SolverTimeout) as info:
        ex_nonzero_discount(graph, obj, options)
    assert info.value.limit == "solver_timeout"
    assert isinstance(info.value, SolverLimitError)
    assert "time budget" in str(info.value)
    # within it: the whole enumeration
    fine = ex_nonzero_discount(graph, obj, SolverOptions(
        max_candidates=10**6, deadline=time.monotonic() + 3600.0))
    assert fine.stats["candidates"] == 2**LAYERS and fine.ret == LAYERS


def test_scratch_stops_training_at_its_deadline():
    graph, obj = ladder(4), objective(4)
    with pytest.raises(SolverTimeout) as info:
        SOLVERS["scratch"](graph, obj, SolverOptions(deadline=time.monotonic() - 1.0))
    assert "after 1 of" in str(info.value)
    done = SOLVERS["scratch"](graph, obj, SolverOptions(deadline=time.monotonic() + 3600.0))
    assert done.reached_goal


@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_no_deadline_changes_nothing(name):
    graph, obj = ladder(4), objective(4)
    with_none = SOLVERS[name](graph, obj, SolverOptions(k=2))
    far = SOLVERS[name](graph, obj, SolverOptions(k=2, deadline=time.monotonic() + 3600.0))
    assert with_none.ret == far.ret == 4.0
    assert with_none.actions.tolist() == far.actions.tolist()
