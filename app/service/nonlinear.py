"""The compose service for a non-linear objective: ``reward`` (a per-step expression over the
terms' rewards) or ``utility`` (of the terms' returns) in ``POST /compose``.

A ``reward`` expression is one more reward on every stored edge, so the solvers that read only
rewards compose it unchanged: the graph gets it as an extra term, weighted 1 while the terms
are weighted 0, and each term's return comes out of the same pass. A ``utility`` is maximised
over the exact Pareto front (:mod:`app.solvers.fronts.utility`). Everything the request says
is checked — the expressions, the names, the solver, the utilities' weights — before a graph
is loaded, and the rewards on every edge the solve may take before it runs.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.contract.compose import ChebyshevUtility, ComposeResponse, TermReturn, UtilityOut
from app.core.expressions import Expression, ExpressionError, FloatArray, parse
from app.core.graph import Graph, TermMeta
from app.core.graph_stochastic import AnyGraph
from app.service.compose import (
    TRUE_MODEL_NOTE,
    BatchAnswer,
    LoadedGraph,
    Resolved,
    _check_work,
    build_objective,
    get_graph,
    n_policy_rows,
    objective_of,
    refusals,
    refuse_repeated_names,
    resolve_terms,
    shape_batch_response,
    shape_response,
    solve,
    term_models,
)
from app.service.config import Settings
from app.service.errors import Invalid
from app.service.front import MAX_OBJECTIVES
from app.service.response_size import Budget
from app.service.schemas import ComposeRequest
from app.service.store.subgraph import GraphCache
from app.solvers import REGISTRY, Objective, Solution
from app.solvers.fronts.pareto import Front, FrontPoint
from app.solvers.fronts.utility import (
    Chebyshev,
    ExpressionUtility,
    Utility,
    UtilityError,
    exact_front,
    guarantee,
    maximise,
)
from app.solvers.registry import READS_REWARDS_ONLY

REWARD_NOTE = ("; the reward of each step is the expression {text!r} of the terms' rewards on "
               "its edge")
STOCHASTIC_REWARD_NOTE = (", applied to each (s, a)'s mean rewards R̂_i(s, a) (the expected "
                          "reward of the expression where the rewards are a function of (s, a))")


def _listed(value: Any, field: str, settings: Settings) -> tuple[list[Any], bool]:
    """A field's items and whether it is a batch (a list), a 422 for an empty one or one past
    ``QSTORE_MAX_WEIGHTS``."""
    if not isinstance(value, list):
        return [value], False
    if not value:
        raise Invalid(f"{field} is an empty list: give at least one", field=field)
    if len(value) > settings.max_weights:
        raise Invalid(f"{len(value)} {field} items exceed this server's limit of "
                      f"{settings.max_weights} a compose (QSTORE_MAX_WEIGHTS)",
                      limit="max_weights", field=field)
    return value, True


def _expression(text: str, field: str) -> Expression:
    try:
        return parse(text)
    except ExpressionError as exc:
        raise Invalid(f"{field}: {exc}", field=field) from None


def _check_mixing(request: ComposeRequest) -> None:
    """One objective a request: weights, a reward or a utility."""
    if request.reward is not None and request.utility is not None:
        raise Invalid("a request gives a reward or a utility, not both", field="utility")
    objective = "reward" if request.reward is not None else "utility"
    if request.weights is not None:
        raise Invalid(f"weights beside {objective}: a request's objective is a weighted sum "
                      f"or a {objective}, so leave weights out", field="weights")
    for i, term in enumerate(request.terms):
        if term.weight is not None:
            raise Invalid(f"term {i} has a weight beside {objective}: the {objective} is the "
                          "objective, so leave the terms' weights out",
                          field=f"terms.{i}.weight", term=i)


def _check_solver(request: ComposeRequest) -> None:
    if request.reward is not None and REGISTRY[request.solver].reads_q:
        ok = ", ".join(repr(n) for n in REGISTRY if n in READS_REWARDS_ONLY)
        raise Invalid(f"solver {request.solver!r} reads the terms' q, and a reward expression "
                      "is a new reward on each edge that no stored q was learnt for: use a "
                      f"solver that reads only rewards ({ok})", field="solver")
    if request.utility is not None and request.solver != "exact":
        raise Invalid(f"solver {request.solver!r}: a utility is maximised over the exact "
                      "Pareto front, not by a solver; leave solver out (or 'exact')",
                      field="solver")


def _utility(spec: ChebyshevUtility | str, field: str, m: int, monotone: bool
             ) -> Chebyshev | Expression:
    """A utility as the request gives it, checked but for its names."""
    if isinstance(spec, str):
        if not monotone:
            raise Invalid("a utility expression is maximised over the Pareto front, which is "
                          "exact only for a utility non-decreasing in each return: declare "
                          "it with monotone: true if it is", field="monotone")
        return _expression(spec, field)
    if len(spec.weights) != m:
        raise Invalid(f"{field}: {len(spec.weights)} weights for {m} terms",
                      field=f"{field}.weights")
    if any(w < 0 for w in spec.weights) or not any(w > 0 for w in spec.weights):
        raise Invalid(f"{field}: a Chebyshev utility's weights are non-negative and not all "
                      "zero (a negative weight makes it decrease in that return)",
                      field=f"{field}.weights")
    if spec.ref is not None and len(spec.ref) != m:
        raise Invalid(f"{field}: ref has {len(spec.ref)} values for {m} terms",
                      field=f"{field}.ref")
    return Chebyshev(weights=tuple(spec.weights),
                     ref=None if spec.ref is None else tuple(spec.ref))


def term_names(request: ComposeRequest, resolved: Resolved) -> list[str]:
    """Each term's name (its own, else its component, else its model's task), unique."""
    names = [term.name or term.component or model.task
             for term, model in zip(request.terms, resolved.models, strict=True)]
    refuse_repeated_names(names)
    return names


def _bind(expression: Expression, names: Sequence[str], field: str) -> None:
    try:
        expression.bind(names)
    except ExpressionError as exc:
        raise Invalid(f"{field}: {exc}", field=field) from None


# --- a per-step reward expression -----------------------------------------------------------


def _edge_text(graph: AnyGraph, edge: int) -> str:
    """An edge (a stochastic model's ``(s, a)``) in env state ids."""
    state = int(graph.states[graph.src_of(np.array([edge]))[0]])
    action = int(graph.action[edge])
    if isinstance(graph, Graph):
        return f"(state {state}, action {action}, next state {int(graph.states[graph.dst[edge]])})"
    return f"(state {state}, action {action})"


def expression_rewards(graph: AnyGraph, expression: Expression, names: Sequence[str],
                       objective: Objective, field: str) -> FloatArray:
    """The expression on every edge (a stochastic model's: every ``(s, a)``), or a 422 naming
    an edge the solve may take — one not out of a goal — where it is not finite."""
    rc = expression.evaluate(dict(zip(names, graph.reward, strict=True)))
    goal = objective.goal_mask(graph)
    used = ~goal[graph.src_of(np.arange(rc.shape[0], dtype=np.int64))]
    bad = np.flatnonzero(used & ~np.isfinite(rc))
    if len(bad):
        e = int(bad[0])
        seen = ", ".join(f"{n} = {float(r):.6g}" for n, r in zip(names, graph.reward[:, e],
                                                                   strict=True))
        raise Invalid(f"{field}: the reward is {rc[e]} on the edge {_edge_text(graph, e)} "
                      f"where {seen} (a division by zero or an overflow); {len(bad)} edges "
                      "have no finite reward", field=field, edges=len(bad))
    rc[~used] = 0.0  # never taken: a goal is absorbing
    return rc


def with_reward(graph: AnyGraph, rc: FloatArray) -> AnyGraph:
    """The graph with ``rc`` as one more term: a stored reward, no q, the first term's visits."""
    nan = np.full((1, rc.shape[0]), np.nan)
    stats = graph.stats
    extra: dict[str, Any] = {}
    if isinstance(graph, Graph):
        extra["visits"] = np.vstack([graph.visits, graph.visits[:1]])
    return replace(
        graph, reward=np.vstack([graph.reward, rc[None, :]]), q=np.vstack([graph.q, nan]),
        meta=(*graph.meta, TermMeta(gamma=graph.meta[0].gamma if graph.meta else None)),
        stats=replace(stats, edges_per_term=(*stats.edges_per_term, graph.n_edges),
                      recovered=(*stats.recovered, False),
                      max_residual=(*stats.max_residual, None)),
        **extra)


def _without_reward(solution: Solution) -> Solution:
    """A solution on :func:`with_reward`'s graph, with the terms' returns only."""
    policy = solution.policy
    if policy is not None:
        policy = replace(policy, expected_returns=policy.expected_returns[:-1])
    return replace(solution, term_returns=solution.term_returns[:-1], policy=policy)


# --- a utility of the returns ----------------------------------------------------------------


def point_solution(graph: AnyGraph, point: FrontPoint, objective: Objective, value: float,
                   text: str, stats: dict[str, float | int | str | bool | None]) -> Solution:
    """A front's point as a compose's answer: its path (a stochastic model's rollout of its
    policy), the utility as its return, no per-step reward; the terms' returns are the
    point's (a stochastic model's: the rollout's, the point's being the policy's expected)."""
    e = point.edges
    choice = e if isinstance(graph, Graph) else graph.choice_of(e)
    local = np.concatenate([[graph.start], graph.dst[e]]).astype(np.int64)
    discount = objective.gamma ** np.arange(len(e), dtype=np.float64)
    returns = point.returns if isinstance(graph, Graph) \
        else tuple((graph.reward[:, choice] @ discount).tolist())
    return Solution(
        edges=e, states=graph.states[local], actions=graph.action[choice].astype(np.int64),
        step_rewards=np.full(len(e), np.nan), ret=value, term_returns=returns,
        reached_goal=bool(objective.goal_mask(graph)[local[-1]]), solver="exact",
        guarantee=text, stats=stats,
        policy=None if point.policy is None else replace(point.policy, expected_return=value))


@dataclass(frozen=True)
class Answer:
    solution: Solution
    utility: UtilityOut


def _maximise(graph: AnyGraph, front: Front, objective: Objective, utility: Utility,
              text: str | None, field: str, stats: dict[str, float | int | str | bool | None]
              ) -> Answer:
    try:
        best = maximise(utility, front)
    except UtilityError as exc:
        raise Invalid(f"{field}: {exc}", field=field) from None
    sol = point_solution(graph, front.points[best.index], objective, best.value,
                         guarantee(utility, front, not isinstance(graph, Graph)), stats)
    out = UtilityOut(kind="expression", value=best.value, expression=text,
                     front_points=len(front.points))
    if isinstance(utility, Chebyshev):
        out = UtilityOut(kind="chebyshev", value=best.value, weights=list(utility.weights),
                         ref=None if best.ref is None else list(best.ref),
                         front_points=len(front.points))
    return Answer(sol, out)


# --- the request -----------------------------------------------------------------------------


def _named(response: ComposeResponse, names: Sequence[str], **fields: Any) -> ComposeResponse:
    returns = [TermReturn.model_validate({**t.model_dump(by_alias=True), "weight": None,
                                          "name": n})
               for t, n in zip(response.term_returns, names, strict=True)]
    return response.model_copy(update={"term_returns": returns, **fields})


def _answer(request: ComposeRequest, resolved: Resolved, loaded: LoadedGraph,
            names: Sequence[str], solutions: list[Solution], batch: bool, t0: float,
            solve_ms: float, extras: list[dict[str, Any]], budget: Budget
            ) -> ComposeResponse | BatchAnswer:
    """The answers as compose shapes them, with the names and each result's ``extras`` (its
    ``reward`` or ``utility``) and no weights; refused by ``budget`` past the answer's cap."""
    budget.floor(len(solutions), steps=sum(len(s.actions) for s in solutions),
                 policy_rows=sum(n_policy_rows(s) for s in solutions))
    if request.dynamics == "true":
        solutions = [replace(s, guarantee=s.guarantee + TRUE_MODEL_NOTE) for s in solutions]
    if not batch:
        return _named(shape_response(request, resolved, loaded, solutions[0], t0), names,
                      **extras[0])
    empty = np.zeros((len(solutions), len(names)))
    answer = shape_batch_response(request, resolved, loaded, empty, solutions, t0, solve_ms,
                                  budget)
    for result, extra in zip(answer.results, extras, strict=True):
        result.update(weights=None, **{k: v.model_dump() if isinstance(v, UtilityOut) else v
                                       for k, v in extra.items()})
    terms = [t.model_copy(update={"name": n})
             for t, n in zip(term_models(request, resolved), names, strict=True)]
    return BatchAnswer(answer.head.model_copy(update={"terms": terms}), answer.results)


def _solve_rewards(request: ComposeRequest, resolved: Resolved, graph: AnyGraph,
                   names: Sequence[str], expressions: Sequence[Expression],
                   fields: Sequence[str], settings: Settings) -> list[Solution]:
    """Each reward expression solved on the graph with it as one more term."""
    m = len(names)
    objective, options = build_objective(request, resolved, settings)
    objective = replace(objective, weights=(0.0,) * m + (1.0,))

    def reward_graph(j: int) -> AnyGraph:
        return with_reward(graph, expression_rewards(graph, expressions[j], names, objective,
                                                     fields[j]))

    # every expression checked on every edge before any solve; a graph at a time (a batch's
    # would not fit in memory at once)
    for j in range(1, len(expressions)):
        expression_rewards(graph, expressions[j], names, objective, fields[j])
    _check_work(request.solver, reward_graph(0), objective, options, settings,
                len(expressions))
    note = "" if isinstance(graph, Graph) else STOCHASTIC_REWARD_NOTE
    solutions = []
    for j, expression in enumerate(expressions):
        with refusals():
            options.check_deadline(request.solver, f"after {j} of {len(expressions)} rewards")
        sol = _without_reward(solve(request, reward_graph(j), objective, options))
        solutions.append(replace(sol, guarantee=sol.guarantee
                                 + REWARD_NOTE.format(text=expression.text) + note))
    return solutions


def _solve_utilities(request: ComposeRequest, resolved: Resolved, graph: AnyGraph,
                     utilities: Sequence[Utility], texts: Sequence[str | None],
                     fields: Sequence[str], settings: Settings) -> list[Answer]:
    """Each utility maximised over the graph's exact Pareto front, computed once."""
    objective = objective_of(resolved, [1.0] * graph.n_terms, request.gamma)
    with refusals():
        front = exact_front(graph, objective, max_points=settings.max_front_points,
                            max_work=settings.max_front_work,
                            deadline=time.monotonic() + settings.solver_timeout)
    stats = {**front.stats, "method": "pareto-utility", "front_method": front.stats["method"],
             "front_points": len(front.points)}
    return [_maximise(graph, front, objective, u, text, f, stats)
            for u, text, f in zip(utilities, texts, fields, strict=True)]


def compose_nonlinear(session: Session, cache: GraphCache, request: ComposeRequest,
                      settings: Settings) -> ComposeResponse | BatchAnswer:
    """A request whose objective is a ``reward`` expression or a ``utility``: everything it
    says checked, then its graph loaded and solved."""
    t0 = time.perf_counter()
    _check_mixing(request)
    _check_solver(request)
    m = len(request.terms)
    field = "reward" if request.reward is not None else "utility"
    items, batch = _listed(request.reward if request.reward is not None else request.utility,
                           field, settings)
    fields = [f"{field}.{j}" if batch else field for j in range(len(items))]
    if field == "utility" and m > MAX_OBJECTIVES:
        raise Invalid(f"{m} terms: a utility is maximised over a front of at most "
                      f"{MAX_OBJECTIVES} objectives", field="terms", limit="front_objectives")
    parsed = [_expression(item, f) if field == "reward" else _utility(item, f, m,
                                                                      request.monotone)
              for item, f in zip(items, fields, strict=True)]
    resolved = resolve_terms(session, cache, request, settings)
    names = term_names(request, resolved)
    for p, f in zip(parsed, fields, strict=True):
        if isinstance(p, Expression):
            _bind(p, names, f)
    loaded = get_graph(session, cache, resolved, request.dynamics)
    t_solve = time.perf_counter()
    if field == "reward":
        solutions = _solve_rewards(request, resolved, loaded.graph, names,
                                   [p for p in parsed if isinstance(p, Expression)], fields,
                                   settings)
        extras: list[dict[str, Any]] = [{"reward": text} for text in items]
    else:
        answers = _solve_utilities(
            request, resolved, loaded.graph,
            [p if isinstance(p, Chebyshev) else ExpressionUtility(p, tuple(names))
             for p in parsed],
            [item if isinstance(item, str) else None for item in items], fields, settings)
        solutions = [a.solution for a in answers]
        extras = [{"utility": a.utility} for a in answers]
    budget = Budget(settings.max_response_bytes, len(solutions), "results",
                    "send fewer rewards or utilities (no more than {fit} fit), or lower the "
                    "horizon")
    return _answer(request, resolved, loaded, names, solutions, batch, t0,
                   (time.perf_counter() - t_solve) * 1e3, extras, budget)
