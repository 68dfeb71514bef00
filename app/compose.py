"""The compose service: validate a request against the store, get its graph, run a solver."""

from __future__ import annotations

import time

import numpy as np
from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import Conflict, Invalid, NotFound
from app.schemas import ComposeRequest, ComposeResponse, ComposeStats, PathStep, TermReturn
from app.solvers import SOLVERS, NoPathError, Objective, SolverLimitError, SolverOptions
from app.store import repository as repo
from app.store.subgraph import GraphCache, cache_key, load_graph


def compose(
    session: Session, cache: GraphCache, request: ComposeRequest, settings: Settings
) -> ComposeResponse:
    t0 = time.perf_counter()
    env = cache.envs.get(request.env)
    if env is None:
        env = repo.get_env(session, request.env)
        if env is None:
            raise NotFound(f"no env named {request.env!r}", env=request.env)
        cache.envs[env.name] = env
    if not request.terms:
        raise Invalid("a compose needs at least one term", field="terms")
    found = repo.get_model_refs(session, [t.model for t in request.terms])
    models = []
    for term in request.terms:
        model = found.get(term.model)
        if model is None:
            raise NotFound(f"no model with id {term.model}", model=term.model)
        if model.env_id != env.id:
            raise Invalid(f"model {model.id} belongs to another env than {env.name!r}",
                          model=model.id)
        if model.status != "ready":
            raise Conflict(
                f"model {model.id} is still {model.status}: seal it before composing",
                model=model.id,
            )
        models.append(model)
    start = env.start if request.start is None else request.start
    if start >= env.n_states:
        raise Invalid(f"start {start} is out of range 0..{env.n_states - 1}", field="start")
    goals = env.goals if request.goals is None else request.goals
    bad = [g for g in goals if g >= env.n_states]
    if bad:
        raise Invalid(f"goal {bad[0]} is out of range 0..{env.n_states - 1}", field="goals")
    if not goals:
        raise Invalid("no goals: the env has none and the request names none", field="goals")
    horizon = env.horizon if request.horizon is None else request.horizon
    if horizon > settings.max_horizon:
        raise Invalid(
            f"horizon {horizon} exceeds this server's limit of {settings.max_horizon} steps",
            limit="max_horizon", field="horizon",
        )

    key = cache_key(models, start)
    graph = cache.get(key)
    hit = graph is not None
    t_load = time.perf_counter()
    if graph is None:
        graph = load_graph(session, env, models, start)
        cache.put(key, graph)
    load_ms = (time.perf_counter() - t_load) * 1000.0

    objective = Objective(
        weights=tuple(t.weight for t in request.terms),
        goals=np.asarray(sorted(set(goals)), dtype=np.int64),
        horizon=horizon,
        gamma=request.gamma,
    )
    try:
        solution = SOLVERS[request.solver](graph, objective, SolverOptions(k=request.k))
    except NoPathError as exc:
        raise Invalid(str(exc), reason="no-path") from exc
    except SolverLimitError as exc:
        raise Invalid(str(exc), limit=exc.limit) from exc

    names = env.action_names
    steps = [
        PathStep(
            state=int(s), action=int(a), action_name=names[int(a)] if names else None,
            next_state=int(s2), reward=float(r),
        )
        for s, a, s2, r in zip(
            solution.states[:-1], solution.actions, solution.states[1:], solution.step_rewards,
            strict=True,
        )
    ]
    gstats = graph.stats
    return ComposeResponse(
        env=env.name,
        solver=solution.solver,
        start=start,
        gamma=request.gamma,
        horizon=horizon,
        path=steps,
        return_=solution.ret,
        term_returns=[
            TermReturn(model=m.id, task=m.task, weight=t.weight, return_=r)
            for m, t, r in zip(models, request.terms, solution.term_returns, strict=True)
        ],
        reached_goal=solution.reached_goal,
        guarantee=solution.guarantee
        + ("; rewards recovered from q by the Bellman residual" if any(gstats.recovered) else ""),
        stats=ComposeStats(
            states=graph.n_states,
            edges=graph.n_edges,
            edges_per_term=list(gstats.edges_per_term),
            left_out=gstats.left_out,
            conflicts=gstats.conflicts,
            unreachable=gstats.unreachable,
            rewards_recovered=list(gstats.recovered),
            max_residual=list(gstats.max_residual),
            is_dag=graph.is_dag,
            method=str(solution.stats.get("method", "")),
            iterations=int(solution.stats.get("iterations") or 0),
            cache_hit=hit,
            load_ms=load_ms,
            solve_ms=float(solution.stats.get("solve_ms") or 0.0),
            total_ms=(time.perf_counter() - t0) * 1000.0,
        ),
    )
