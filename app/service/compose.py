"""The compose service: validate a request against the store, get its graph, run a solver."""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
import orjson
from sqlalchemy.orm import Session

from app.contract.compose import (
    BatchComposeResponse,
    BatchStats,
    ComposeResponse,
    ComposeStats,
    PathStep,
    PolicyStep,
    Term,
    TermModel,
    TermReturn,
    TransferSource,
)
from app.core.graph import FloatArray, MissingQError
from app.core.graph_stochastic import AnyGraph, RewardsNeededError, StochasticGraph, build_any_graph
from app.core.mdp import EnvModel, TabularMDP
from app.envs import registry
from app.envs.codec import Codec
from app.envs.registry import BuiltEnv
from app.envs.true_model import reached_shape, true_edges
from app.service.config import Settings
from app.service.errors import Conflict, Invalid, NotFound
from app.service.response_size import POLICY_ROW_BYTES, Budget
from app.service.schemas import ComposeRequest
from app.service.store import aliases as alias_repo
from app.service.store import envs as env_repo
from app.service.store import models as model_repo
from app.service.store.subgraph import GraphCache, cache_key, load_graph
from app.service.store.tables import Env
from app.solvers import (
    REGISTRY,
    NoPathError,
    Objective,
    Solution,
    SolverLimitError,
    SolverOptions,
    dqn_note,
)
from app.solvers.common import Policy
from app.solvers.registry import READS_REWARDS_ONLY, SOLVER_NAMES
from app.solvers.work import dp_work, dynamic_programming

log = logging.getLogger(__name__)


def _served_kind(env: Env) -> str | None:
    """The env's kind when it is registered, has params and this server may build it."""
    if env.kind is None or not registry.is_known(env.kind) or env.params is None:
        return None
    return None if registry.server_refuses(env.kind, env.params) is not None else env.kind


def built_env(env: Env) -> BuiltEnv | None:
    """The env's model and codec when its ``kind`` is a registered env kind and its params
    build an env of its shape (cached by the registry); ``None`` otherwise (an env registered
    by hand, or under a kind's name with params that build another env)."""
    kind = _served_kind(env)
    if kind is None or env.params is None:
        return None
    try:
        # capped at the env's own size: params that say more cost nothing to refuse
        built = registry.build(kind, env.params, max_states=int(env.n_states))
    except (registry.EnvBuildError, MemoryError):
        return None
    if built.model.n_states != env.n_states or built.model.n_actions != env.n_actions:
        return None
    return built


def simulator(env: Env) -> TabularMDP | None:
    """The env's full model when its kind is registered and deterministic (see
    :func:`built_env`)."""
    model = env_model(env)
    return model if isinstance(model, TabularMDP) else None


def env_model(env: Env) -> EnvModel | None:
    """The env's full model, deterministic or stochastic, when its kind is registered (see
    :func:`built_env`): what ``scratch`` trains in."""
    built = built_env(env)
    return None if built is None else replace(built.model, name=env.name)


Scalar = float | int | str | bool | None


def _scalars(stats: dict[str, Any]) -> dict[str, Scalar]:
    """A solver's stats as JSON scalars: numpy scalars unwrapped, anything else as text."""
    out: dict[str, Scalar] = {}
    for key, value in stats.items():
        if isinstance(value, np.generic):
            value = value.item()
        out[key] = value if value is None or isinstance(value, float | int | str | bool) \
            else str(value)
    return out


def _stat(stats: dict[str, Scalar], key: str) -> float | None:
    value = stats.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _int_stat(stats: dict[str, Scalar], key: str) -> int | None:
    value = _stat(stats, key)
    return None if value is None else round(value)


class TermsRequest(Protocol):
    """What :func:`resolve_terms` reads of a request: ``POST /compose``'s or ``/front``'s."""

    @property
    def env(self) -> str: ...
    @property
    def terms(self) -> Sequence[Term]: ...
    @property
    def start(self) -> int | None: ...
    @property
    def goals(self) -> Sequence[int] | None: ...
    @property
    def horizon(self) -> int | None: ...


def _check_limits(request: TermsRequest, settings: Settings) -> None:
    """The request's own caps (the horizon's needs the env, so it is checked later)."""
    if len(request.terms) > settings.max_terms:
        raise Invalid(f"{len(request.terms)} terms exceed this server's limit of "
                      f"{settings.max_terms} terms a compose", limit="max_terms", field="terms")
    if not isinstance(request, ComposeRequest):
        return
    # the names a request gives, whatever its objective: a weighted sum echoes them, and a
    # reward or a utility calls the terms by them (with their defaults: nonlinear.term_names)
    refuse_repeated_names([t.name for t in request.terms])
    if request.k is not None and request.k > settings.max_k:
        raise Invalid(f"k = {request.k} exceeds this server's limit of {settings.max_k}",
                      limit="max_k", field="k")
    if request.max_candidates is not None and request.max_candidates > settings.max_candidates:
        raise Invalid(f"max_candidates = {request.max_candidates} exceeds this server's limit "
                      f"of {settings.max_candidates}", limit="max_candidates",
                      field="max_candidates")


def refuse_repeated_names(names: Sequence[str | None]) -> None:
    """Names are unique in a request: a term named as an earlier one is a 422 naming its
    field and the name (``None``: a term without one)."""
    first: dict[str, int] = {}
    for i, name in enumerate(names):
        if name is None:
            continue
        if name in first:
            raise Invalid(f"term {i} is named {name!r}, as term {first[name]} is: give the "
                          "terms distinct names ('name')", field=f"terms.{i}.name", term=i,
                          name=name)
        first[name] = i


def _check_work(solver: str, graph: AnyGraph, objective: Objective, options: SolverOptions,
                settings: Settings, solves: int = 1) -> None:
    """Refuse, before it starts, a solve (or a batch of ``solves``) estimated past
    ``QSTORE_MAX_SOLVE_WORK``."""
    _refuse_work(solver, REGISTRY[solver].estimate(graph, objective, options) * solves,
                 graph.n_edges, int(objective.horizon), settings)


def _refuse_work(solver: str, work: int, n_edges: int, horizon: int, settings: Settings
                 ) -> None:
    if work > settings.max_solve_work:
        raise Invalid(
            f"solver {solver!r} is estimated at {work} steps of work on this graph "
            f"({n_edges} edges, horizon {horizon}), over this server's limit "
            f"of {settings.max_solve_work} (QSTORE_MAX_SOLVE_WORK): lower the horizon"
            + (f" or {knob}" if (knob := REGISTRY[solver].work_knob) else ""),
            limit="max_solve_work", estimate=work,
        )


def check_true_shape(solver: str, resolved: Resolved, built: BuiltEnv, settings: Settings,
                     solves: int = 1) -> None:
    """The caps a compose on the env's own model can be refused by, checked on the shape of
    its graph (:func:`~app.envs.true_model.reached_shape`, one compiled pass) before the
    graph is built: the solver's own cap on the shape (exact's table of best edges) and the
    dynamic programming's work, on a deterministic env (a stochastic one's table depends on
    when its values converge)."""
    if built.stochastic:
        return
    spec = REGISTRY[solver]
    if spec.shape_limit is None and spec.work is not dynamic_programming:
        return
    shape = reached_shape(built, resolved.start)
    log.info("env %s's own model from state %d: %d states, %d edges, %s", resolved.env.name,
             resolved.start, shape.states, shape.edges,
             "with cycles" if shape.max_depth is None else f"longest path {shape.max_depth}")
    if spec.shape_limit is not None:
        refused = spec.shape_limit(shape.states, shape.max_depth, resolved.horizon)
        if refused is not None:
            raise Invalid(str(refused), limit=refused.limit)
    if spec.work is dynamic_programming:
        _refuse_work(solver, dp_work(shape.edges, shape.max_depth, resolved.horizon) * solves,
                     shape.edges, resolved.horizon, settings)


def _split_ref(ref: str) -> tuple[str, str]:
    task, _, alias = ref.partition("@")
    return task, alias


def _model_ids(session: Session, env: Env, request: TermsRequest) -> list[int]:
    """Each term's model id: as given, or its ``task@alias`` resolved within the env."""
    refs = {t.model: _split_ref(t.model) for t in request.terms if isinstance(t.model, str)}
    resolved = alias_repo.resolve_refs(session, env.id, list(refs.values())) if refs else {}
    ids = []
    for i, term in enumerate(request.terms):
        if isinstance(term.model, int):
            ids.append(term.model)
            continue
        task, alias = refs[term.model]
        model_id = resolved.get((task, alias))
        if model_id is None:
            why = ("it has no ready version" if alias == alias_repo.LATEST
                   else f"no model of task {task!r} has that alias")
            raise Invalid(f"term {i}: no model {term.model!r} in env {env.name!r} ({why})",
                          field=f"terms.{i}.model", term=i)
        ids.append(model_id)
    return ids


@dataclass(frozen=True)
class Resolved:
    """A compose request checked against the store: its env, each term's model, and the
    start, goals and horizon it runs with (the request's, or the env's defaults)."""

    env: Env
    models: list[model_repo.ModelRef]
    components: list[str | None]
    """Per term, the component of a vector-reward model it composes."""
    start: int
    goals: list[int]
    horizon: int


@dataclass(frozen=True)
class LoadedGraph:
    graph: AnyGraph
    cache_hit: bool
    load_ms: float


def _env(session: Session, cache: GraphCache, name: str) -> Env:
    env = cache.envs.get(name)
    if env is None:
        env = env_repo.get_env(session, name)
        if env is None:
            raise NotFound(f"no env named {name!r}", env=name)
        cache.envs[env.name] = env
    return env


def _check_component(i: int, term: Term, model: model_repo.ModelRef) -> str | None:
    """The component a term composes: the one it names of a vector-reward model's, that
    model's only one if it has one (nothing to choose), none of a one-reward model."""
    field = f"terms.{i}.component"
    if model.components is None:
        if term.component is not None:
            raise Invalid(f"term {i}: model {model.id} has one reward (no components), so it "
                          f"has no component {term.component!r}: leave 'component' out",
                          field=field, term=i, model=model.id, component=term.component)
        return None
    names = ", ".join(map(repr, model.components))
    if term.component is None and len(model.components) == 1:
        return model.components[0]
    if term.component is None:
        raise Invalid(f"term {i}: model {model.id} has components {names}: name the one to "
                      "compose with 'component'", field=field, term=i, model=model.id,
                      components=list(model.components))
    if term.component not in model.components:
        raise Invalid(f"term {i}: model {model.id} has no component {term.component!r} (it "
                      f"has {names})", field=field, term=i, model=model.id,
                      component=term.component, components=list(model.components))
    return term.component


def _ready_models(session: Session, env: Env, request: TermsRequest
                  ) -> tuple[list[model_repo.ModelRef], list[str | None]]:
    """Each term's model, sealed and of ``env``, and the component it composes."""
    ids = _model_ids(session, env, request)
    found = model_repo.get_model_refs(session, ids)
    models, components = [], []
    for i, model_id in enumerate(ids):
        model = found.get(model_id)
        if model is None:
            raise NotFound(f"no model with id {model_id}", model=model_id)
        if model.env_id != env.id:
            raise Invalid(f"model {model.id} belongs to another env than {env.name!r}",
                          model=model.id)
        if model.status != "ready":
            raise Conflict(
                f"model {model.id} is still {model.status}: seal it before composing",
                model=model.id,
            )
        components.append(_check_component(i, request.terms[i], model))
        models.append(model)
    return models, components


def resolve_terms(
    session: Session, cache: GraphCache, request: TermsRequest, settings: Settings
) -> Resolved:
    """The request checked against the server's caps and the store, or the 4xx it earns."""
    env = _env(session, cache, request.env)
    if not request.terms:
        raise Invalid("a compose needs at least one term", field="terms")
    _check_limits(request, settings)
    models, components = _ready_models(session, env, request)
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
    return Resolved(env=env, models=models, components=components,
                    start=start, goals=list(goals), horizon=horizon)


def term_models(request: TermsRequest, resolved: Resolved) -> list[TermModel]:
    """Each term's model, as a batch or a front names them once."""
    return [TermModel(model=m.id, task=m.task, ref=t.model if isinstance(t.model, str) else None,
                      component=c, name=t.name)
            for m, t, c in zip(resolved.models, request.terms, resolved.components, strict=True)]


TRUE_MODEL_REVISION = -1
"""The cache key's revision of a term composed on the env's own model, which never changes."""
TRUE_MODEL_NOTE = ("; composed on the env's own model (dynamics: true): its transitions are the "
                   "env's P and its rewards the env's, so the values are exact for the env "
                   "itself")
_RECORDED_WORDING = (
    ("the estimated model P̂ = n(s, a, s')/n(s, a), pooled over the terms' models, with each "
     "term's reward its mean over the outcomes it recorded per (s, a)",
     "the env's own model (its P and its rewards)"),
    ("on the stored graph (P̂ of the edges every term recorded)", "on the env's own model"),
    ("the estimated model P̂", "the env's own model"),
    ("over the stored graph", "over the env's own model"),
    ("scored on P̂", "scored on the env's P"),
    (" to a goal, over the edges every term recorded, has", " to a goal has"),
    (", over the edges every term recorded", ""),
    (" whose every step (while steps remain) is an (s, a) every term recorded", ""),
    (" whose every step, while steps remain, is an (s, a) every term recorded", ""),
    (" whose every step while steps remain is an (s, a) every term recorded", ""),
)
"""What a solver's guarantee says of the recorded edges, and what it says on the env's own
model instead: there nothing was recorded, and every (s, a) of the env is in the graph."""
_LEAST_VISITED = re.compile(r"; its least-visited \(s, a\) was recorded [^;]*")


def true_model_guarantee(guarantee: str) -> str:
    """A guarantee as it holds for a compose or a front on the env's own model: the solver's
    wording for recorded edges left out (and its least-visited count, which would be P's
    integer counts, not visits), what the true model adds said instead."""
    for recorded, true in _RECORDED_WORDING:
        guarantee = guarantee.replace(recorded, true)
    return _LEAST_VISITED.sub("", guarantee) + TRUE_MODEL_NOTE


def true_graph(resolved: Resolved, check: Callable[[BuiltEnv], None] | None = None
               ) -> AnyGraph:
    """The terms composed on the env's own model (``dynamics: "true"``): its transitions
    (:func:`app.envs.true_model.true_edges`) and, for each term, the env's reward that its
    component (else its model's task) names. ``check`` sees the built env before its graph
    is built (the caps its shape decides)."""
    env = resolved.env
    built = built_env(env)
    if built is None:
        raise Invalid(f"env {env.name!r} has no model this server builds (it was registered "
                      "by hand, or its kind's params do not build it): compose it on its "
                      "recorded edges", field="dynamics")
    names = [c if c is not None else m.task
             for m, c in zip(resolved.models, resolved.components, strict=True)]
    for i, name in enumerate(names):
        if name not in built.reward_names:
            raise Invalid(f"term {i}: env {env.name!r} has no reward {name!r} (it has "
                          f"{', '.join(map(repr, built.reward_names))}): name one as the "
                          "term's component, or use a model of that task",
                          field=f"terms.{i}", term=i)
    if check is not None:
        check(built)
    edges = [replace(e, meta=replace(m.meta, component=c)) for e, m, c in zip(
        true_edges(built, names), resolved.models, resolved.components, strict=True)]
    return build_any_graph(edges, int(env.n_actions), resolved.start,
                           np.asarray(sorted(env.goals), dtype=np.int64))


def get_graph(session: Session, cache: GraphCache, resolved: Resolved,
              dynamics: str = "recorded", check: Callable[[BuiltEnv], None] | None = None
              ) -> LoadedGraph:
    """The terms' common graph from the start, from the cache or loaded into it (or built
    from the env's own model: :func:`true_graph`, ``check`` seeing the env before)."""
    true = dynamics == "true"
    key = cache_key(resolved.models, resolved.start, resolved.components)
    if true:
        key = (key[0], tuple((m, TRUE_MODEL_REVISION, c) for m, _, c in key[1]))
    graph = cache.get(key)
    t_load = time.perf_counter()
    if graph is not None:
        return LoadedGraph(graph, cache_hit=True, load_ms=(time.perf_counter() - t_load) * 1e3)
    # a cold load of a large model takes seconds: say it began, and what it built
    models = [m.id for m in resolved.models]
    log.info("building the graph of env %s (%s dynamics), models %s, from state %d",
             resolved.env.name, dynamics, models, resolved.start)
    try:
        graph = true_graph(resolved, check) if true else load_graph(
            session, resolved.env, resolved.models, resolved.start, resolved.components)
    except (MissingQError, RewardsNeededError) as exc:
        raise Invalid(str(exc), model=exc.model_id) from exc
    load_ms = (time.perf_counter() - t_load) * 1e3
    log.info("built the graph of env %s, models %s: %d states, %d edges in %.0f ms",
             resolved.env.name, models, graph.n_states, graph.n_edges, load_ms)
    cache.put(key, graph)
    return LoadedGraph(graph, cache_hit=False, load_ms=load_ms)


def build_objective(
    request: ComposeRequest, resolved: Resolved, settings: Settings
) -> tuple[Objective, SolverOptions]:
    """What the solver maximises, and the knobs and deadline it runs under."""
    objective = objective_of(resolved, term_weights(request), request.gamma)
    options = SolverOptions(
        k=request.k,
        env=env_model(resolved.env) if REGISTRY[request.solver].needs_env else None,
        deadline=time.monotonic() + settings.solver_timeout,
        max_front_points=settings.max_front_points,
        max_oracle_calls=settings.max_oracle_calls,
        max_front_work=settings.max_front_work,
        seed=request.seed,
        **({} if request.max_candidates is None else {"max_candidates": request.max_candidates}),
    )
    return objective, options


def term_weights(request: ComposeRequest) -> list[float]:
    """The terms' weights (1 where a term gives none)."""
    return [1.0 if t.weight is None else t.weight for t in request.terms]


def objective_of(resolved: Resolved, weights: Sequence[float], gamma: float) -> Objective:
    return Objective(
        weights=tuple(weights),
        goals=np.asarray(sorted(set(resolved.goals)), dtype=np.int64),
        horizon=resolved.horizon,
        gamma=gamma,
    )


def batch_weights(request: ComposeRequest, settings: Settings) -> FloatArray | None:
    """``weights`` as a matrix, ``None`` for a single compose; a 422 naming what is wrong:
    an empty list, more vectors than ``QSTORE_MAX_WEIGHTS``, a term with a weight of its
    own (a batch's weights are its rows), a vector of the wrong length."""
    if request.weights is None:
        return None
    if not request.weights:
        raise Invalid("weights is empty: give at least one weight vector, or leave weights out "
                      "and put a weight on each term", field="weights")
    if len(request.weights) > settings.max_weights:
        raise Invalid(f"{len(request.weights)} weight vectors exceed this server's limit of "
                      f"{settings.max_weights} a compose", limit="max_weights", field="weights")
    weighted = [i for i, t in enumerate(request.terms) if t.weight is not None]
    if weighted:
        i = weighted[0]
        raise Invalid(f"term {i} has a weight and the request gives weights: a batch's "
                      "weights are its rows, so leave the terms' weights out",
                      field=f"terms.{i}.weight", term=i)
    m = len(request.terms)
    for i, row in enumerate(request.weights):
        if len(row) != m:
            raise Invalid(f"weight vector {i} has {len(row)} weights for {m} terms",
                          field=f"weights.{i}", index=i)
    return np.asarray(request.weights, dtype=np.float64).reshape(len(request.weights), m)


@contextmanager
def refusals() -> Iterator[None]:
    """A solver's refusals as 422s: no path, or a limit (named)."""
    try:
        yield
    except NoPathError as exc:
        raise Invalid(str(exc), reason="no-path") from exc
    except SolverLimitError as exc:
        raise Invalid(str(exc), limit=exc.limit, **exc.extra) from exc


_REWARDS_ONLY = " or ".join(repr(n) for n in [n for n in SOLVER_NAMES
                                                if n in READS_REWARDS_ONLY][:2])
"""The first two built-in solvers that read no q, in the registry's order."""


def _require_q(graph: AnyGraph, solver: str) -> None:
    """A solver that reads q needs it on every edge it runs on, for every term."""
    for i, missing in enumerate(graph.missing_q()):
        if missing:
            model = graph.meta[i].model_id
            raise Invalid(
                f"term {i}: solver {solver!r} reads q, and model {model} stores no q on "
                f"{missing} of the {graph.n_edges} edges it would run on: compose it with a "
                f"solver that reads only rewards, such as {_REWARDS_ONLY}",
                term=i, model=model, field="solver")


def solve(
    request: ComposeRequest, graph: AnyGraph, objective: Objective, options: SolverOptions
) -> Solution:
    """The request's solver on the graph; its refusals as 422s."""
    spec = REGISTRY[request.solver]
    with refusals():
        if spec.reads_q and spec.supports(graph):
            _require_q(graph, spec.name)
        return spec.run(graph, objective, options)


RESPONSE_CHUNK = 256
"""Weight vectors a batch solves between two checks of its answer's least size."""


def solve_batch(
    request: ComposeRequest, graph: AnyGraph, weights: FloatArray, objective: Objective,
    options: SolverOptions, budget: Budget,
) -> list[Solution]:
    """The request's solver for every row of ``weights``, a chunk at a time, refused (by
    ``budget``) as soon as the paths and policies solved so far pass the answer's cap; the
    solver's refusals as 422s."""
    spec = REGISTRY[request.solver]
    solutions: list[Solution] = []
    steps = rows = 0
    with refusals():
        if spec.reads_q and spec.supports(graph):
            _require_q(graph, spec.name)
        for lo in range(0, len(weights), RESPONSE_CHUNK):
            part = spec.solve_many(graph, weights[lo:lo + RESPONSE_CHUNK], objective, options)
            steps += sum(len(sol.actions) for sol in part)
            rows += sum(n_policy_rows(sol) for sol in part)
            solutions.extend(part)
            budget.floor(len(solutions), steps=steps, policy_rows=rows)
    return solutions


def n_policy_rows(solution: Solution) -> int:
    """The rows of a stochastic answer's policy (0 for a path)."""
    return 0 if solution.policy is None else len(solution.policy.states)


def env_codec(env: Env) -> Codec | None:
    """The codec of the env's kind (cached by the registry), or ``None``: an env registered
    by hand, or one whose kind cannot give it here (say, the extra ``gym`` missing)."""
    kind = _served_kind(env)
    if kind is None or env.params is None:
        return None
    try:
        codec = registry.codec(kind, env.params)
    except registry.EnvBuildError:
        return None
    return codec if codec.size == env.n_states else None


def _steps(env: Env, solution: Solution) -> list[dict[str, Any]]:
    """The path's steps as :class:`~app.contract.PathStep` fields, each state's observation
    decoded by the env's codec (only the path's states are)."""
    names = env.action_names
    codec = env_codec(env)
    states = solution.states.tolist()
    seen = [None] * len(states) if codec is None else [codec.decode_json(s) for s in states]
    return [
        {"state": s, "action": a, "action_name": names[a] if names else None,
         "next_state": s2, "reward": r, "observation": seen[i], "next_observation": seen[i + 1]}
        for i, (s, a, s2, r) in enumerate(zip(
            states[:-1], solution.actions.tolist(), states[1:], solution.step_rewards.tolist(),
            strict=True,
        ))
    ]


def _batch_paths(env: Env, solutions: Sequence[Solution], budget: Budget
                 ) -> list[orjson.Fragment]:
    """Each solution's path as the JSON of :func:`_steps` by orjson, byte for byte, for a
    batch's thousands of steps: a step's fields but its reward are serialized once per
    distinct path (a batch's vectors share few) into a template, every reward in one call,
    and no dict is built per step. Each path's bytes (and its policy's least) are spent from
    ``budget`` as they are made."""
    names = env.action_names
    codec = env_codec(env)
    templates: dict[tuple[bytes, bytes], bytes] = {}
    lengths = [len(sol.actions) for sol in solutions]
    # a float's JSON holds no comma: the list's items are the rewards' own JSON
    rewards = orjson.dumps(np.concatenate([sol.step_rewards for sol in solutions]).tolist()
                           )[1:-1].split(b",") if sum(lengths) else []
    out = []
    at = 0
    for sol, n in zip(solutions, lengths, strict=True):
        key = (sol.states.tobytes(), sol.actions.tobytes())
        template = templates.get(key)
        if template is None:
            states, actions = sol.states.tolist(), sol.actions.tolist()
            seen = [None] * len(states) if codec is None else [codec.decode_json(s)
                                                              for s in states]
            # {"state": …, "next_state": …,"reward": %b, "observation": …, "next_observation": …}
            steps = [
                orjson.dumps({"state": s, "action": a,
                              "action_name": names[a] if names else None,
                              "next_state": s2})[:-1].replace(b"%", b"%%")
                + b',"reward":%b,'
                + orjson.dumps({"observation": seen[i],
                                "next_observation": seen[i + 1]})[1:].replace(b"%", b"%%")
                for i, (s, a, s2) in enumerate(zip(states[:-1], actions, states[1:],
                                                   strict=True))]
            template = templates[key] = b"[" + b",".join(steps) + b"]"
        path = template % tuple(rewards[at:at + n])
        budget.spend(len(path) + n_policy_rows(sol) * POLICY_ROW_BYTES)
        out.append(orjson.Fragment(path))
        at += n
    return out


def _path(env: Env, solution: Solution) -> list[PathStep]:
    return [PathStep(**step) for step in _steps(env, solution)]


def policy_rows(env: Env, policy: Policy) -> list[dict[str, Any]]:
    """A policy's rows as :class:`~app.contract.PolicyStep` fields (observations by the env's
    codec)."""
    names = env.action_names
    codec = env_codec(env)
    return [
        {"state": s, "steps_left": None if k < 0 else k, "action": a,
         "action_name": names[a] if names else None,
         "observation": None if codec is None else codec.decode_json(s)}
        for s, k, a in zip(policy.states.tolist(), policy.steps_left.tolist(),
                           policy.actions.tolist(), strict=True)
    ]


def policy_fields(env: Env, solution: Solution) -> dict[str, Any]:
    """A stochastic answer's policy fields of :class:`~app.contract.ComposeResponse` (and of a
    batch's results), as plain data; ``{}`` for a path."""
    policy = solution.policy
    if policy is None:
        return {}
    return {"policy": policy_rows(env, policy), "expected_return": policy.expected_return,
            "expected_returns": list(policy.expected_returns),
            "min_visits": policy.min_visits, "goal_probability": policy.goal_probability}


def graph_report(loaded: LoadedGraph, t0: float, solve_ms: float) -> dict[str, Any]:
    """The :class:`~app.contract.GraphReport` fields; ``t0`` is when the request began."""
    graph = loaded.graph
    gstats = graph.stats
    return {
        "states": graph.n_states,
        "edges": graph.n_edges,
        "edges_per_term": list(gstats.edges_per_term),
        "left_out": gstats.left_out,
        "conflicts": gstats.conflicts,
        "unreachable": gstats.unreachable,
        "rewards_recovered": list(gstats.recovered),
        "max_residual": list(gstats.max_residual),
        "is_dag": graph.is_dag,
        "stochastic": isinstance(graph, StochasticGraph),
        "state_actions": graph.n_choices if isinstance(graph, StochasticGraph) else None,
        "cache_hit": loaded.cache_hit,
        "load_ms": loaded.load_ms,
        "solve_ms": solve_ms,
        "total_ms": (time.perf_counter() - t0) * 1000.0,
    }


def full_guarantee(graph: AnyGraph, guarantee: str, solver: str) -> str:
    """A solver's guarantee with what the graph adds to it."""
    recovered = any(graph.stats.recovered)
    return (guarantee + ("; rewards recovered from q by the Bellman residual" if recovered
                         else "") + dqn_note(graph, solver))


def shape_response(
    request: ComposeRequest, resolved: Resolved, loaded: LoadedGraph, solution: Solution,
    t0: float,
) -> ComposeResponse:
    """The solver's answer as the REST contract's response; ``t0`` is when the request began."""
    graph, models = loaded.graph, resolved.models
    sstats = _scalars(solution.stats)
    source = None
    won = _int_stat(sstats, "source_term")
    if won is not None and 0 <= won < len(models):
        source = TransferSource(model=models[won].id, task=models[won].task, term=won)
    return ComposeResponse(
        env=resolved.env.name,
        solver=solution.solver,
        start=resolved.start,
        gamma=request.gamma,
        horizon=resolved.horizon,
        path=_path(resolved.env, solution),
        return_=solution.ret,
        term_returns=[
            TermReturn(model=tm.model, task=tm.task, weight=w, return_=r, ref=tm.ref,
                       component=tm.component, name=tm.name)
            for tm, w, r in zip(term_models(request, resolved), term_weights(request),
                                solution.term_returns, strict=True)
        ],
        reached_goal=solution.reached_goal,
        guarantee=full_guarantee(graph, solution.guarantee, request.solver),
        stats=ComposeStats(
            **graph_report(loaded, t0, _stat(sstats, "solve_ms") or 0.0),
            method=str(sstats.get("method") or ""),
            iterations=_int_stat(sstats, "iterations") or 0,
            k=_int_stat(sstats, "k"),
            edges_kept=_int_stat(sstats, "edges_kept"),
            candidates=_int_stat(sstats, "candidates"),
            pruned_pct=_stat(sstats, "pruned_pct"),
            train_ms=_stat(sstats, "train_ms"),
            solver_stats=sstats,
        ),
        source=source,
        **_policy_models(resolved.env, solution),
    )


def _policy_models(env: Env, solution: Solution) -> dict[str, Any]:
    fields = policy_fields(env, solution)
    if fields:
        fields["policy"] = [PolicyStep(**row) for row in fields["policy"]]
    return fields


@dataclass(frozen=True)
class BatchAnswer:
    """A batch compose's :class:`~app.contract.BatchComposeResponse`: its results stay plain
    dicts (a thousand vectors are tens of thousands of path steps, and a model per step would
    cost more than the solves) and go out by orjson; the envelope is a checked model."""

    head: BatchComposeResponse
    """Everything but ``results`` (empty there)."""
    results: list[dict[str, Any]]
    """:class:`~app.contract.BatchResult` fields, by alias; each ``path`` already JSON."""

    def to_json(self) -> bytes:
        body = self.head.model_dump(mode="json", by_alias=True)
        body["results"] = self.results
        return orjson.dumps(body)


def shape_batch_response(
    request: ComposeRequest, resolved: Resolved, loaded: LoadedGraph, weights: FloatArray,
    solutions: list[Solution], t0: float, solve_ms: float, budget: Budget,
) -> BatchAnswer:
    """A batch's answers, one result per weight vector; a result repeats the guarantee only
    where it differs from the first's."""
    graph = loaded.graph
    guarantee = solutions[0].guarantee
    sstats = _scalars(solutions[0].stats)
    results = [
        {"weights": row, "path": path, "return": sol.ret,
         "term_returns": list(sol.term_returns), "reached_goal": sol.reached_goal,
         "guarantee": None if sol.guarantee == guarantee
         else full_guarantee(graph, sol.guarantee, request.solver),
         **policy_fields(resolved.env, sol)}
        for row, sol, path in zip(weights.tolist(), solutions,
                                  _batch_paths(resolved.env, solutions, budget),
                                  strict=True)
    ]
    head = BatchComposeResponse(
        env=resolved.env.name,
        solver=solutions[0].solver,
        start=resolved.start,
        gamma=request.gamma,
        horizon=resolved.horizon,
        terms=term_models(request, resolved),
        results=[],
        guarantee=full_guarantee(graph, guarantee, request.solver),
        stats=BatchStats(**graph_report(loaded, t0, solve_ms), vectors=len(solutions),
                         method=str(sstats.get("method") or ""), solver_stats=sstats),
    )
    return BatchAnswer(head, results)


def compose(
    session: Session, cache: GraphCache, request: ComposeRequest, settings: Settings
) -> ComposeResponse | BatchAnswer:
    """One weight vector (the terms' weights), or a batch (``weights``) on one graph (a
    ``reward`` expression or a ``utility``: :mod:`app.service.nonlinear`, which builds on this
    module's steps)."""
    t0 = time.perf_counter()
    resolved = resolve_terms(session, cache, request, settings)
    weights = batch_weights(request, settings)
    solves = 1 if weights is None else len(weights)
    loaded = get_graph(session, cache, resolved, request.dynamics, lambda built: (
        check_true_shape(request.solver, resolved, built, settings, solves)))
    objective, options = build_objective(request, resolved, settings)
    _check_work(request.solver, loaded.graph, objective, options, settings, solves)
    if weights is not None:
        budget = Budget(settings.max_response_bytes, len(weights), "weight vectors",
                        "send fewer weight vectors (no more than {fit} fit), or lower the horizon")
        t_solve = time.perf_counter()
        solutions = solve_batch(request, loaded.graph, weights, objective, options, budget)
        if request.dynamics == "true":
            solutions = [replace(s, guarantee=true_model_guarantee(s.guarantee))
                         for s in solutions]
        return shape_batch_response(request, resolved, loaded, weights, solutions, t0,
                                    (time.perf_counter() - t_solve) * 1000.0, budget)
    solution = solve(request, loaded.graph, objective, options)
    Budget(settings.max_response_bytes, 1, "path", "lower the horizon").floor(
        1, steps=len(solution.actions), policy_rows=n_policy_rows(solution))
    if request.dynamics == "true":
        solution = replace(solution, guarantee=true_model_guarantee(solution.guarantee))
    return shape_response(request, resolved, loaded, solution, t0)
