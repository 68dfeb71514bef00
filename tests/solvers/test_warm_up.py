"""The start-up warm-up compiles every kernel variant a compose reaches: after it, building
graphs from snapshots (the smallest dtypes, keys some term leaves out) and solving them with
each solver compiles nothing new, so that no first request pays for a compilation."""

from __future__ import annotations

import contextlib
import sys
from dataclasses import replace

import numpy as np
from numba.core.registry import CPUDispatcher

from app.core.graph import ModelEdges, TermMeta, build_graph
from app.core.graph import warm_up as warm_up_graph
from app.core.graph_stochastic import warm_up as warm_up_stochastic_graph
from app.service.store import snapshots
from app.solvers import SOLVERS, Objective, SolverOptions, warm_up
from app.solvers.common import NoPathError, SolverLimitError

WIDTH = 5
TRAINS_A_POLICY = ("scratch", "dqn-greedy")  # training: no graph kernels of their own


def _signatures() -> dict[str, set[str]]:
    """Every compiled specialisation of every kernel in ``app``."""
    found: dict[str, set[str]] = {}
    for name, module in list(sys.modules.items()):
        if name.startswith("app."):
            for value in list(vars(module).values()):
                if isinstance(value, CPUDispatcher):
                    key = f"{value.py_func.__module__}.{value.py_func.__qualname__}"
                    found[key] = {str(s) for s in value.signatures}
    return found


def _grid_term(moves: list[tuple[int, int]], drop: int, seed: int,
               reward: str = "int") -> ModelEdges:
    """A grid's edges in key order with ``drop`` of them left out, through a snapshot's
    encoding: int8 ids, int8 or float32 rewards, int16 visits."""
    rng = np.random.default_rng(seed)
    cells = np.arange(WIDTH * WIDTH)
    r, c = cells // WIDTH, cells % WIDTH
    parts = []
    for a, (dr, dc) in enumerate(moves):
        ok = (r + dr >= 0) & (r + dr < WIDTH) & (c + dc >= 0) & (c + dc < WIDTH)
        parts.append((cells[ok], np.full(int(ok.sum()), a), ((r + dr) * WIDTH + c + dc)[ok]))
    src, action, dst = (np.concatenate([p[i] for p in parts]) for i in range(3))
    order = np.lexsort((action, src))
    kept = np.sort(rng.permutation(len(src))[drop:])
    src, action, dst = src[order][kept], action[order][kept], dst[order][kept]
    n = len(src)
    rewards = (rng.integers(-5, 6, n).astype(np.float64) if reward == "int"
               else rng.random(n).astype(np.float32).astype(np.float64))
    edges = ModelEdges(src, action, dst, rng.random(n), rewards, rng.integers(1, 300, n), 0.9,
                       TermMeta(gamma=0.9, algorithm="q-learning"))
    layout, block = snapshots.encode(edges)
    decoded = snapshots.decode(layout, block, edges.gamma, edges.meta)
    assert decoded is not None and decoded.src.dtype == np.int8
    return decoded


def test_after_the_warm_up_a_compose_compiles_nothing() -> None:
    warm_up_graph()
    warm_up_stochastic_graph()
    warm_up()
    before = _signatures()
    dag, cycles = [(0, 1), (1, 0)], [(0, 1), (1, 0), (0, -1), (-1, 0)]
    goal = np.array([WIDTH * WIDTH - 1])
    cases = [
        ([_grid_term(dag, 0, 1), _grid_term(dag, 0, 2)], 2),  # the same keys
        ([_grid_term(dag, 3, 3), _grid_term(dag, 2, 4, "float32")], 2),  # keys left out
        ([_grid_term(cycles, 3, 5), _grid_term(cycles, 1, 6)], 4),
        ([_grid_term(dag, 1, 7), replace(_grid_term(dag, 0, 8), reward=np.full(40, np.nan))],
         2),  # rewards recovered from q
    ]
    solved = 0
    for terms, n_actions in cases:
        graph = build_graph(terms, n_actions, 0, goal)
        for name, solver in sorted(SOLVERS.items()):
            if name in TRAINS_A_POLICY:
                continue
            gamma = 0.9 if name == "ex-nonzero-discount" else 1.0
            objective = Objective((1.0,) * len(terms), goal, 4 * WIDTH, gamma)
            try:
                solver(graph, objective, SolverOptions(k=2))
                solved += 1
            except (NoPathError, SolverLimitError):  # ex-nonzero-discount on cycles
                pass
    assert solved >= 3 * (len(SOLVERS) - len(TRAINS_A_POLICY))
    after = _signatures()
    compiled = {name: after[name] - before.get(name, set()) for name in after}
    assert {name: new for name, new in compiled.items() if new} == {}


def test_after_the_warm_up_a_stochastic_compose_compiles_nothing() -> None:
    from app.core.graph_stochastic import build_stochastic_graph
    from app.solvers.fronts.stochastic_pareto import stochastic_pareto_front
    from app.solvers.registry import REGISTRY
    from tests.stochastic_mdps import random_problem

    warm_up_stochastic_graph()
    warm_up()
    before = _signatures()
    solved = 0
    for seed in range(6):  # through a snapshot's small dtypes, and unsorted
        problem = random_problem(np.random.default_rng(seed), n_states=7, n_actions=3, terms=2)
        terms = []
        for edges in problem.model_edges(np.random.default_rng(seed) if seed % 2 else None):
            edges = replace(edges, meta=TermMeta(gamma=0.9, algorithm="q-learning"))
            if seed % 2 == 0:
                layout, block = snapshots.encode(edges)
                decoded = snapshots.decode(layout, block, edges.gamma, edges.meta,
                                           stochastic=True)
                assert decoded is not None and decoded.visits.dtype == np.int8
                edges = decoded
            terms.append(edges)
        graph = build_stochastic_graph(terms, problem.n_actions, problem.start)
        objective = Objective((1.0, 0.5), np.array(sorted(problem.goals)), 8, 0.9)
        for name, spec in sorted(REGISTRY.items()):
            if spec.stochastic is None or name in TRAINS_A_POLICY:
                continue
            try:
                spec.stochastic(graph, objective, SolverOptions(k=2))
                solved += 1
            except NoPathError:
                pass
        with contextlib.suppress(NoPathError, SolverLimitError):
            stochastic_pareto_front(graph, objective, None, max_points=100)
    assert solved >= 6
    after = _signatures()
    compiled = {name: after[name] - before.get(name, set()) for name in after}
    assert {name: new for name, new in compiled.items() if new} == {}
