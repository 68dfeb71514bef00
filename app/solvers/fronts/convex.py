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
from scipy.spatial import HalfspaceIntersection, QhullError

from app.graph import FloatArray, Graph, IntArray
from app.solvers.common import Objective, SolverLimitError, SolverOptions
from app.solvers.exact import exact_many
from app.solvers.fronts.pareto import REL_TOL, Front, FrontPoint

CONVEX_GUARANTEE = (
    "exact over the stored graph: the convex coverage set (every vector of per-term returns "
    "that is the best Σ w_i·return_i for some weights w ≥ 0, Σ w = 1) of paths of at most {h} "
    "steps from the start that end on entering a goal, over the edges every term recorded; "
    "each point with a path that attains it and a weight at which it is optimal"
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
    keep: list[FloatArray] = []
    for row in w:
        if not any(np.all(np.abs(row - k) <= 1e-9) for k in keep):
            keep.append(row)
    return np.array(keep).reshape(len(keep), w.shape[1])


def convex_front(
    graph: Graph, objective: Objective, options: SolverOptions | None, *, max_points: int,
    max_calls: int,
) -> Front:
    """The CCS (``objective.weights`` are not used). Raises
    :class:`~app.solvers.NoPathError` if no path reaches a goal, :class:`SolverLimitError`
    (``limit`` ``max_front_work`` or ``max_points``) past a cap — never a partial front."""
    t0 = time.perf_counter()
    m = graph.n_terms
    found: list[tuple[FloatArray, FloatArray, IntArray]] = []  # (returns, weight, edges)
    checked = np.empty((0, m))
    pending = np.eye(m)
    calls = rounds = 0
    while len(pending):
        if calls + len(pending) > max_calls:
            raise SolverLimitError(
                f"OLS would call the exact oracle more than {max_calls} times "
                "(QSTORE_MAX_FRONT_WORK) before the convex coverage set is complete",
                limit="max_front_work")
        rounds += 1
        solutions = exact_many(graph, pending, objective, options)
        calls += len(pending)
        grew = False
        for w, sol in zip(pending, solutions, strict=True):
            value = np.asarray(sol.term_returns, dtype=np.float64)
            best = max((float(w @ r) for r, _, _ in found), default=-np.inf)
            better = not found or w @ value > best + REL_TOL * max(1.0, abs(best))
            if better and not any(np.all(np.abs(value - r) <= _tol(r)) for r, _, _ in found):
                found.append((value, w, sol.edges))
                grew = True
        checked = np.vstack([checked, pending])
        if not grew:
            break
        corners = corner_weights(np.array([r for r, _, _ in found]))
        new = [c for c in corners if not np.any(np.all(np.abs(checked - c) <= 1e-9, axis=1))]
        pending = np.array(new).reshape(len(new), m)
    kept = convex_indices(np.array([r for r, _, _ in found]))
    if len(kept) > max_points:
        raise SolverLimitError(
            f"the convex coverage set has {len(kept)} points, more than max_points = "
            f"{max_points}", limit="max_points")
    points = tuple(
        FrontPoint(returns=tuple(found[i][0].tolist()), edges=found[i][2],
                   weight=tuple(found[i][1].tolist()))
        for i in kept
    )
    return Front(
        points=points, kind="convex",
        guarantee=CONVEX_GUARANTEE.format(h=int(objective.horizon)),
        stats={"method": "ols", "oracle_calls": calls, "rounds": rounds,
               "found": len(found), "solve_ms": (time.perf_counter() - t0) * 1000.0},
    )


def convex_indices(vectors: FloatArray) -> list[int]:
    """The vectors whose region of optimal weights has an interior (in order)."""
    if len(vectors) == 1:
        return [0]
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
