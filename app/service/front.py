"""The front service: validate a ``POST /front`` against the store, get its graph (as compose
does, on the recorded edges or the env's own model), compute the Pareto front or the convex
coverage set, and measure it."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.contract.compose import PolicyStep
from app.contract.fronts import (
    FrontMetricsOut,
    FrontPointOut,
    FrontRequest,
    FrontResponse,
    FrontStats,
    FrontStep,
)
from app.core.graph import Graph
from app.envs.registry import BuiltEnv
from app.envs.true_model import reached_shape
from app.service.compose import (
    LoadedGraph,
    Resolved,
    full_guarantee,
    get_graph,
    graph_report,
    objective_of,
    policy_rows,
    refusals,
    resolve_terms,
    term_models,
    true_model_guarantee,
)
from app.service.config import Settings
from app.service.errors import Invalid
from app.service.response_size import Budget
from app.service.store.subgraph import GraphCache
from app.solvers import SolverLimitError, SolverOptions
from app.solvers.fronts.ccs import cached_ccs
from app.solvers.fronts.convex import first_round_work
from app.solvers.fronts.metrics import front_metrics
from app.solvers.fronts.pareto import Front, FrontPoint, least_work
from app.solvers.fronts.utility import exact_front

MAX_OBJECTIVES = 8
"""The most terms of a front: OLS's corner weights grow fast with the dimension, and EUM's
weights are shipped for 2–8 objectives."""


def _check(request: FrontRequest, settings: Settings) -> int:
    """The request's own rules; returns its ``max_points``."""
    m = len(request.terms)
    if m < 2:
        raise Invalid(f"a front needs at least 2 objectives, one a term; got {m} term"
                      f"{'' if m == 1 else 's'}", field="terms")
    if m > MAX_OBJECTIVES:
        raise Invalid(f"{m} terms: a front has at most {MAX_OBJECTIVES} objectives",
                      field="terms", limit="front_objectives")
    weighted = [i for i, t in enumerate(request.terms) if t.weight is not None]
    if weighted:
        raise Invalid(f"term {weighted[0]} has a weight: a front's terms are objectives, "
                      "without weights", field=f"terms.{weighted[0]}.weight", term=weighted[0])
    if request.ref_point is not None and len(request.ref_point) != m:
        raise Invalid(f"ref_point has {len(request.ref_point)} values for {m} terms",
                      field="ref_point")
    max_points = request.max_points or settings.max_front_points
    if max_points > settings.max_front_points:
        raise Invalid(f"max_points = {max_points} exceeds this server's limit of "
                      f"{settings.max_front_points}", limit="max_front_points",
                      field="max_points")
    return max_points


def _check_true_shape(request: FrontRequest, resolved: Resolved, built: BuiltEnv,
                      settings: Settings) -> None:
    """A front on a deterministic env's own model is refused from the shape of its graph
    (one compiled pass over the env's transitions) before the graph is built, where the
    least work it must do — the Pareto kernel's first pass, OLS's first round of exact
    solves — is past ``QSTORE_MAX_FRONT_WORK``."""
    if built.stochastic:
        return
    shape = reached_shape(built, resolved.start)
    if request.kind == "pareto":
        floor, what = least_work(shape.states, shape.edges), "the Pareto kernel's first pass"
    else:
        floor = first_round_work(len(request.terms), shape.edges, shape.max_depth,
                                 resolved.horizon)
        floor_of = "horizon × edges" if shape.max_depth is None else "edges"
        what = f"OLS's first {len(request.terms)} exact solves ({floor_of} each)"
    if floor > settings.max_front_work:
        raise Invalid(
            f"env {resolved.env.name!r}'s own model reaches {shape.states} states and "
            f"{shape.edges} edges from state {resolved.start}: {what} alone is {floor} units "
            f"of work, past QSTORE_MAX_FRONT_WORK = {settings.max_front_work}; ask for a "
            "shorter horizon or fewer objectives, use the recorded edges, or raise the setting",
            limit="max_front_work", cap=settings.max_front_work, estimate=floor)


def _compute(resolved: Resolved, loaded: LoadedGraph, request: FrontRequest, settings: Settings,
             max_points: int) -> tuple[Front, dict[str, Any]]:
    objective = objective_of(resolved, [1.0] * len(request.terms), request.gamma)
    graph = loaded.graph
    deadline = time.monotonic() + settings.solver_timeout
    if request.kind == "pareto":
        front = exact_front(graph, objective, max_points=max_points,
                            max_work=settings.max_front_work, deadline=deadline)
        return front, dict(front.stats)
    options = SolverOptions(deadline=deadline, max_front_points=settings.max_front_points,
                            max_oracle_calls=settings.max_oracle_calls,
                            max_front_work=settings.max_front_work)
    front, cached = cached_ccs(graph, objective, options)
    if len(front.points) > max_points:
        raise SolverLimitError(f"the convex coverage set has {len(front.points)} points, more "
                               f"than max_points = {max_points}", limit="max_points")
    return front, {**front.stats, "ccs_cached": cached}


def _point(resolved: Resolved, loaded: LoadedGraph, point: FrontPoint) -> FrontPointOut:
    """A front's point, its path as steps; a stochastic model's path is one rollout of the
    point's policy (its edges are outcomes)."""
    graph, names = loaded.graph, resolved.env.action_names
    e = point.edges
    edge = e if isinstance(graph, Graph) else graph.choice_of(e)
    src = graph.states[graph.src_of(edge)].tolist() if len(e) else []
    rewards = graph.reward[:, edge].T.tolist()  # a stochastic model's: its (s, a)'s expected
    steps = [
        FrontStep.model_construct(state=s, action=a, action_name=names[a] if names else None,
                                  next_state=d, rewards=r)
        for s, a, d, r in zip(src, graph.action[edge].tolist(),
                              graph.states[graph.dst[e]].tolist(), rewards, strict=True)
    ]
    policy = None if point.policy is None else [
        PolicyStep.model_construct(**row) for row in policy_rows(resolved.env, point.policy)]
    return FrontPointOut.model_construct(
        returns=list(point.returns), path=steps,
        weight=None if point.weight is None else list(point.weight), policy=policy)


def _guarantee(request: FrontRequest, loaded: LoadedGraph, guarantee: str) -> str:
    full = full_guarantee(loaded.graph, guarantee, "exact")
    return true_model_guarantee(full) if request.dynamics == "true" else full


def front(
    session: Session, cache: GraphCache, request: FrontRequest, settings: Settings
) -> FrontResponse:
    t0 = time.perf_counter()
    max_points = _check(request, settings)
    resolved = resolve_terms(session, cache, request, settings)
    loaded = get_graph(session, cache, resolved, request.dynamics,
                       lambda built: _check_true_shape(request, resolved, built, settings))
    t_solve = time.perf_counter()
    with refusals():
        result, stats = _compute(resolved, loaded, request, settings, max_points)
    steps = sum(len(p.edges) for p in result.points)
    Budget(settings.max_response_bytes, len(result.points), "points",
           "ask for fewer points (max_points: no more than {fit} fit), or lower the horizon").floor(
        len(result.points), front_steps=steps, rewards=steps * len(request.terms),
        policy_rows=sum(0 if p.policy is None else len(p.policy.states)
                        for p in result.points))
    values = np.array([p.returns for p in result.points], dtype=np.float64)
    ref = None if request.ref_point is None else np.asarray(request.ref_point, dtype=np.float64)
    metrics = front_metrics(values, ref)
    solve_ms = (time.perf_counter() - t_solve) * 1000.0
    return FrontResponse(
        env=resolved.env.name, kind=request.kind, start=resolved.start, gamma=request.gamma,
        horizon=resolved.horizon, terms=term_models(request, resolved),
        points=[_point(resolved, loaded, p) for p in result.points],
        guarantee=_guarantee(request, loaded, result.guarantee),
        metrics=FrontMetricsOut(hypervolume=metrics.hypervolume,
                                ref_point=list(metrics.ref_point), eum=metrics.eum,
                                eum_weights=metrics.eum_weights, sparsity=metrics.sparsity,
                                note=metrics.note),
        stats=FrontStats(**graph_report(loaded, t0, solve_ms),
                         method=str(stats.get("method") or ""), points=len(result.points),
                         solver_stats=stats),
    )
