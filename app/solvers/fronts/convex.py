"""The convex coverage set over the stored graph, by Optimistic Linear Support.

OLS (Roijers, Whiteson & Oliehoek, *Computing convex coverage sets for faster multi-objective
coordination*, JAIR 2015) finds the CCS — the return vectors optimal for some weights ``w ≥ 0,
Σ w = 1`` — with a single-objective oracle, here :func:`app.solvers.exact.exact_many`, which is
exact over the stored graph (DAGs and cycles, any γ). It keeps a partial CCS ``S`` and calls
the oracle at the *corner weights* of ``u_S(w) = max_{V∈S} w·V``, the vertices of the
piecewise-linear upper surface over the weight simplex (the simplex's own vertices first). An
oracle answer better than ``u_S`` at a corner joins ``S``; when the oracle improves on no
corner, ``S`` is a CCS: ``u* − u_S`` is convex on each region where ``u_S`` is linear, so its
largest value is at a vertex of one, a corner weight.

Corners are computed exactly as the vertices of the polytope ``{(w, y) : w ∈ simplex,
y ≥ w·V for V ∈ S}`` by a halfspace intersection (Qhull, through scipy). All corners not yet
checked are sent to the oracle at once, one compiled batch a round: the front is returned
whole or not at all, so OLS's priority queue — which orders corners for an anytime answer —
changes nothing but the order of the calls. At the end, vectors optimal only where another
ties (on a face of the weight simplex, say) are dropped: a vector stays if it is strictly best
at the centroid of the corners where it is optimal, i.e. its region has an interior. Each
point reports the corner weight at which the oracle returned it, where it is optimal.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from scipy.spatial import HalfspaceIntersection, QhullError

from app.core.graph import FloatArray, Graph, IntArray
from app.core.graph_stochastic import AnyGraph
from app.solvers.common import Objective, Policy, SolverLimitError, SolverOptions
from app.solvers.exact import exact_many, exact_stochastic_many
from app.solvers.fronts.pareto import REL_TOL, BoolArray, Front, FrontPoint
from app.solvers.work import dp_work, stochastic_dp

CONVEX_GUARANTEE = (
    "exact over the stored graph: the convex coverage set (every vector of per-term returns "
    "that is the best Σ w_i·return_i for some weights w ≥ 0, Σ w = 1) of paths of at most {h} "
    "steps from the start that end on entering a goal, over the edges every term recorded; "
    "each point with a path that attains it and a weight at which it is optimal"
)


ADVICE = ("ask for fewer objectives (terms) or a shorter horizon (each exact solve costs "
          "horizon × edges on a graph with cycles)")

SAME_WEIGHT = 1e-9
"""Two corner weights within this on every coordinate are one corner."""

CORNER_WORK = 4096
"""Units of work (edge relaxations of the oracle) a corner weight costs to compute: Qhull
spends 10–40 µs a vertex in 3–8 objectives on this project's machine, an oracle's relaxation
about 10 ns."""


STOCHASTIC_CONVEX_GUARANTEE = (
    "exact for the estimated model P̂: the convex coverage set (every vector of per-term "
    "expected returns that is the best Σ w_i·E[return_i] for some weights w ≥ 0, Σ w = 1) of "
    "the policies over at most {h} steps from the start whose every step, while steps remain, "
    "is an (s, a) every term recorded; each point with its policy, one rollout of it and a "
    "weight at which it is optimal"
)


def _tol(x: FloatArray) -> FloatArray:
    return REL_TOL * np.maximum(1.0, np.abs(x))


def corner_weights(vectors: FloatArray) -> FloatArray:
    """The vertices of ``u_S(w) = max_V w·V`` over the weight simplex (rows of weights)."""
    n, m = vectors.shape
    if m == 1:  # the simplex is one point
        return np.ones((1, 1))
    scale = max(1.0, float(np.abs(vectors).max()))
    v = vectors / scale
    top = float(v.max()) + 2.0
    # x = (w_1 … w_{m−1}, y), w_m = 1 − Σ w_i; rows [A | b] with A·x + b ≤ 0
    rows = [np.concatenate([v[:, :-1] - v[:, -1:], -np.ones((n, 1)), v[:, -1:]], axis=1)]
    for i in range(m - 1):
        row = np.zeros(m + 1)
        row[i] = -1.0
        rows.append(row[np.newaxis])
    rows.append(np.concatenate([np.ones(m - 1), [0.0, -1.0]])[np.newaxis])
    rows.append(np.concatenate([np.zeros(m - 1), [1.0, -top]])[np.newaxis])
    halfspaces = np.vstack(rows)
    w0 = np.full(m, 1.0 / m)
    inside = np.concatenate([w0[:-1], [(float((v @ w0).max()) + top) / 2.0]])
    try:
        points = HalfspaceIntersection(halfspaces, inside).intersections
    except QhullError:
        # a degenerate arrangement Qhull cannot triangulate as given: joggled, the vertices
        # move by ~1e-11 of the (scaled) values, well inside the oracle's tolerance
        points = HalfspaceIntersection(halfspaces, inside, qhull_options="QJ").intersections
    points = points[points[:, -1] < top - 0.5]  # the cap's own vertices are not corners
    w = np.concatenate([points[:, :-1], 1.0 - points[:, :-1].sum(axis=1, keepdims=True)], axis=1)
    w = np.clip(w, 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    return _unique_rows(w)


def _unique_rows(w: FloatArray) -> FloatArray:
    return w[_first_of_near(np.ascontiguousarray(w), SAME_WEIGHT)]


@njit(nogil=True, cache=True)
def _within(a: FloatArray, b: FloatArray, tol: float) -> bool:
    for i in range(a.shape[0]):  # noqa: SIM110 (numba compiles loops, not generators)
        if abs(a[i] - b[i]) > tol:
            return False
    return True


@njit(nogil=True, cache=True)
def _keys(rows: FloatArray, tol: float) -> tuple[FloatArray, float]:
    """A generic projection of the rows, and how far apart two rows within ``tol`` on every
    coordinate can project (twice the bound: the projection rounds). Rows to compare are
    found as neighbours in it, since corners often share coordinates (0 on a face of the
    simplex) but not a projection: ``O(n log n)`` for corners that are apart, where
    comparing every pair is quadratic (a fruit tree of depth 7 has 10⁴ corners)."""
    m = rows.shape[1]
    p = np.sqrt(np.arange(2.0, m + 2.0))
    return rows @ p, 2.0 * tol * p.sum()


@njit(nogil=True, cache=True)
def _first_of_near(rows: FloatArray, tol: float) -> BoolArray:
    """Which rows to keep, in order: each unless a row kept before it is within ``tol`` on
    every coordinate."""
    n = rows.shape[0]
    key, width = _keys(rows, tol)
    order = np.argsort(key, kind="mergesort")
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    keep = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        hit = False
        for step in (-1, 1):
            q = pos[i] + step
            while not hit and 0 <= q < n and abs(key[order[q]] - key[i]) <= width:
                j = order[q]
                hit = j < i and keep[j] and _within(rows[i], rows[j], tol)
                q += step
        keep[i] = not hit
    return keep


@njit(nogil=True, cache=True)
def _near_any(rows: FloatArray, ref: FloatArray, tol: float) -> BoolArray:
    """Whether each row is within ``tol`` on every coordinate of some row of ``ref``."""
    ref_key, width = _keys(ref, tol)
    order = np.argsort(ref_key, kind="mergesort")
    sorted_key = ref_key[order]
    key, _ = _keys(rows, tol)
    out = np.zeros(rows.shape[0], dtype=np.bool_)
    for i in range(rows.shape[0]):
        q = np.searchsorted(sorted_key, key[i] - width)
        while not out[i] and q < sorted_key.shape[0] and sorted_key[q] <= key[i] + width:
            out[i] = _within(rows[i], ref[order[q]], tol)
            q += 1
    return out


@njit(nogil=True, cache=True)
def _admit(pending: FloatArray, values: FloatArray, found: FloatArray, n_found: int,
           tol: float) -> tuple[IntArray, int]:
    """OLS's update of a round, in the corners' order: the oracle's value at corner ``w``
    joins the partial CCS (``found[:n_found]``, with room for every corner) if ``w·value``
    beats the best ``w·V`` there by more than ``tol`` (relative) and no vector there equals it
    within ``tol``. Returns the corners admitted and the new ``n_found``."""
    m = values.shape[1]
    admitted = np.empty(pending.shape[0], dtype=np.int64)
    k = 0
    for c in range(pending.shape[0]):
        own = 0.0
        for t in range(m):
            own += pending[c, t] * values[c, t]
        best = -np.inf
        for f in range(n_found):
            at = 0.0
            for t in range(m):
                at += pending[c, t] * found[f, t]
            best = max(best, at)
        if n_found and not own > best + tol * max(1.0, abs(best)):
            continue
        same = False
        for f in range(n_found):
            same = True
            for t in range(m):
                if abs(values[c, t] - found[f, t]) > tol * max(1.0, abs(found[f, t])):
                    same = False
                    break
            if same:
                break
        if same:
            continue
        found[n_found] = values[c]
        n_found += 1
        admitted[k] = c
        k += 1
    return admitted[:k], n_found


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels."""
    rows = np.array([[0.0, 1.0], [0.5, 0.5], [0.0, 1.0]])
    _first_of_near(rows, SAME_WEIGHT)
    _near_any(rows, rows[:1], SAME_WEIGHT)
    _admit(rows, rows, np.empty((3, 2)), 0, REL_TOL)


def first_round_work(m: int, n_edges: int, max_depth: int | None, horizon: int) -> int:
    """The work of OLS's first round, the ``m`` vertices of the weight simplex, on a
    deterministic graph of this shape: a floor decided before any solve."""
    return m * dp_work(n_edges, max_depth, horizon)


def oracle_work(graph: AnyGraph, objective: Objective) -> int:
    """An oracle call's work, from the graph's shape: the exact solve's edge relaxations (on a
    stochastic model its outcomes', with a value column a term)."""
    if isinstance(graph, Graph):
        return dp_work(graph.n_edges, graph.max_depth, int(objective.horizon))
    return stochastic_dp(graph, objective, graph.n_terms)


def convex_front(
    graph: AnyGraph, objective: Objective, options: SolverOptions | None, *, max_points: int,
    max_calls: int,
) -> Front:
    """The CCS (``objective.weights`` are not used). Raises
    :class:`~app.solvers.NoPathError` if no path reaches a goal, :class:`SolverLimitError`
    past a cap — never a partial front: ``max_oracle_calls``; ``max_front_work`` before a
    round whose oracle calls (each :func:`oracle_work` units) would take the work past
    ``options.max_front_work``, or once the corner weights computed (:data:`CORNER_WORK`
    each) do — one Qhull call, which is not interrupted;
    ``solver_timeout`` (``options.deadline``, checked between rounds and inside the oracle's
    batches); ``max_points``."""
    t0 = time.perf_counter()
    m = graph.n_terms
    per_call = oracle_work(graph, objective)
    cap = (options or SolverOptions()).max_front_work
    work = 0
    found: list[tuple[FloatArray, FloatArray, IntArray]] = []  # (returns, weight, edges)
    policies: list[Policy | None] = []  # a stochastic model's point is a policy's
    values = np.empty((0, m))  # found's returns, with room for a round's admissions
    checked = np.empty((0, m))
    pending = corners = np.eye(m)
    calls = rounds = 0
    while len(pending):
        if calls + len(pending) > max_calls:
            raise SolverLimitError(
                f"OLS would call the exact oracle more than {max_calls} times "
                f"(QSTORE_MAX_ORACLE_CALLS) before the convex coverage set is complete, after "
                f"{calls} calls and {len(found)} points: {ADVICE}", limit="max_oracle_calls",
                cap=max_calls, work=work, oracle_calls=calls)
        if work + len(pending) * per_call > cap:
            raise SolverLimitError(
                f"OLS would pass its work cap, QSTORE_MAX_FRONT_WORK = {cap} units, with its "
                f"next {len(pending)} exact solves of {per_call} units each (edge relaxations "
                f"of the oracle), after {work} units, {calls} "
                f"solves and {len(found)} points: {ADVICE}, or raise the setting",
                limit="max_front_work", cap=cap, work=work, oracle_calls=calls)
        if options is not None and rounds:
            options.check_deadline("convex (OLS)", f"after {calls} exact solves")
        rounds += 1
        solutions = (exact_many(graph, pending, objective, options) if isinstance(graph, Graph)
                     else exact_stochastic_many(graph, pending, objective, options))
        calls += len(pending)
        work += len(pending) * per_call
        # a stochastic model's oracle answers a policy: its expected returns
        answers = np.array([sol.term_returns if sol.policy is None
                            else sol.policy.expected_returns for sol in solutions],
                           dtype=np.float64)
        values = np.concatenate([values[: len(found)], np.empty_like(answers)])
        admitted, _ = _admit(pending, answers, values, len(found), REL_TOL)
        found.extend((answers[c], pending[c], solutions[c].edges) for c in admitted.tolist())
        policies.extend(solutions[c].policy for c in admitted.tolist())
        checked = np.vstack([checked, pending])
        if not len(admitted):
            break
        corners = corner_weights(values[: len(found)])
        work += len(corners) * CORNER_WORK
        if work > cap:
            raise SolverLimitError(
                f"OLS passed its work cap, QSTORE_MAX_FRONT_WORK = {cap} units, computing the "
                f"{len(corners)} corner weights of its {len(found)} points ({CORNER_WORK} "
                f"units each), after {calls} exact solves: {ADVICE}, or raise the setting",
                limit="max_front_work", cap=cap, work=work, oracle_calls=calls,
                corners=len(corners))
        pending = corners[~_near_any(corners, checked, SAME_WEIGHT)]
    # the last corners are the found set's: they grew, or no corner was left unchecked
    kept = convex_indices(values[: len(found)], corners)
    if len(kept) > max_points:
        raise SolverLimitError(
            f"the convex coverage set has {len(kept)} points, more than max_points = "
            f"{max_points}", limit="max_points")
    points = tuple(
        FrontPoint(returns=tuple(found[i][0].tolist()), edges=found[i][2],
                   weight=tuple(found[i][1].tolist()), policy=policies[i])
        for i in kept
    )
    return Front(
        points=points, kind="convex",
        guarantee=(CONVEX_GUARANTEE if isinstance(graph, Graph)
                   else STOCHASTIC_CONVEX_GUARANTEE).format(h=int(objective.horizon)),
        stats={"method": "ols", "oracle_calls": calls, "rounds": rounds,
               "found": len(found), "work": work,
               "solve_ms": (time.perf_counter() - t0) * 1000.0},
    )


def convex_indices(vectors: FloatArray, corners: FloatArray | None = None) -> list[int]:
    """The vectors whose region of optimal weights has an interior (in order); ``corners``:
    their corner weights, if known."""
    if len(vectors) == 1:
        return [0]
    if corners is None:
        corners = corner_weights(vectors)
    values = corners @ vectors.T  # [corner, vector]
    best = values.max(axis=1, keepdims=True)
    optimal = values >= best - _tol(best)
    kept = []
    for i in range(len(vectors)):
        if not optimal[:, i].any():
            continue
        c = corners[optimal[:, i]].mean(axis=0)
        at = vectors @ c
        others = np.delete(at, i)
        if at[i] > others.max() + float(_tol(at[i : i + 1])[0]):
            kept.append(i)
    return kept
