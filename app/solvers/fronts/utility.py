"""A non-linear utility of the terms' returns, maximised over the exact Pareto front.

A utility ``u(R_1, …, R_m)`` of the returns is not a sum of per-step rewards, so no dynamic
program over the steps optimises it; but if ``u`` is non-decreasing in each return, some best
path is Pareto-optimal (replace any path by one that dominates it: ``u`` does not drop), so
the best point of the exact front (:mod:`app.solvers.fronts.pareto`) is the best path of the
stored graph. On a stochastic model the front is that of the deterministic stationary
policies' expected returns (:mod:`app.solvers.fronts.stochastic_pareto`), and so is the
optimum.

Two kinds: Chebyshev (Tchebycheff) ``u = −max_i w_i · (z_i − R_i)`` with ``w ≥ 0``, monotone
by construction, which reaches every Pareto point where its weights are right, concave parts
of a front included; and an expression of :mod:`app.core.expressions` over the terms' names, which
the caller declares monotone and :func:`check_monotone` checks on the box the front spans.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.core.expressions import Expression, FloatArray
from app.core.graph import Graph
from app.core.graph_stochastic import AnyGraph
from app.solvers.common import Objective, SolverOptions
from app.solvers.fronts.pareto import REL_TOL, Front, pareto_front
from app.solvers.fronts.stochastic_pareto import stochastic_pareto_front


class UtilityError(ValueError):
    """A utility that cannot be maximised over the front; ``field`` names what is wrong."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Chebyshev:
    weights: tuple[float, ...]
    ref: tuple[float, ...] | None = None
    """The reference point ``z``; ``None``: the front's utopia point plus one."""


@dataclass(frozen=True)
class ExpressionUtility:
    expression: Expression
    names: tuple[str, ...]
    """The terms' names, in order: the expression's variables."""


Utility = Chebyshev | ExpressionUtility


@dataclass(frozen=True)
class Maximum:
    """The front's point a utility prefers: its index, the utility there and the reference
    point a Chebyshev utility used (``None`` for an expression)."""

    index: int
    value: float
    ref: tuple[float, ...] | None


def exact_front(graph: AnyGraph, objective: Objective, *, max_points: int, max_work: int,
                deadline: float | None = None) -> Front:
    """The exact Pareto front of the graph's terms: over its paths, or over a stochastic
    model's deterministic stationary policies."""
    if isinstance(graph, Graph):
        return pareto_front(graph, objective, max_points=max_points, max_work=max_work,
                            deadline=deadline)
    return stochastic_pareto_front(graph, objective, SolverOptions(deadline=deadline),
                                   max_points=max_points)


def _chebyshev(utility: Chebyshev, values: FloatArray) -> tuple[FloatArray, FloatArray]:
    w = np.asarray(utility.weights, dtype=np.float64)
    ref = (values.max(axis=0) + 1.0 if utility.ref is None
           else np.asarray(utility.ref, dtype=np.float64))
    with np.errstate(over="ignore", invalid="ignore"):
        return -np.max(w * (ref - values), axis=1), ref


def _evaluate(utility: ExpressionUtility, values: FloatArray) -> FloatArray:
    return utility.expression.evaluate(dict(zip(utility.names, values.T, strict=True)))


def check_monotone(utility: ExpressionUtility, values: FloatArray) -> None:
    """Refuse a utility that decreases in some return on the box the front's points span:
    raising one return of a point to the front's best (its utopia coordinate) must not lower
    ``u``, lowering it to the front's worst (its nadir coordinate) must not raise it. A front
    of one point spans no box: nothing to check."""
    best, worst = values.max(axis=0), values.min(axis=0)
    here = _evaluate(utility, values)
    for i, name in enumerate(utility.names):
        for bound, sign, moved in ((best, 1.0, "raised"), (worst, -1.0, "lowered")):
            probe = values.copy()
            probe[:, i] = bound[i]
            there = _evaluate(utility, probe)
            tol = REL_TOL * np.maximum(1.0, np.maximum(np.abs(here), np.abs(there)))
            bad = np.flatnonzero(sign * (there - here) < -tol)
            if len(bad):
                j = int(bad[0])
                raise UtilityError(
                    f"the utility is declared monotone but is not on the front: at the point "
                    f"{values[j].tolist()} it is {here[j]:.6g}, and with {name!r} {moved} to "
                    f"{bound[i]:.6g} it is {there[j]:.6g}; a utility that is not "
                    "non-decreasing in each return may prefer a dominated path, which the "
                    "front does not keep", field="utility")


def maximise(utility: Utility, front: Front) -> Maximum:
    """The front's point of the highest utility (the first of equal ones)."""
    values = np.array([p.returns for p in front.points], dtype=np.float64)
    ref: FloatArray | None = None
    if isinstance(utility, Chebyshev):
        u, ref = _chebyshev(utility, values)
    else:
        check_monotone(utility, values)
        u = _evaluate(utility, values)
    bad = np.flatnonzero(~np.isfinite(u))
    if len(bad):
        raise UtilityError(f"the utility is {u[bad[0]]} at the front's point "
                           f"{values[bad[0]].tolist()} (a division by zero or an overflow)",
                           field="utility")
    j = int(np.argmax(u))
    return Maximum(index=j, value=float(u[j]),
                   ref=None if ref is None else tuple(ref.tolist()))


def guarantee(utility: Utility, front: Front, stochastic: bool) -> str:
    """What the answer is optimal over, and why."""
    why = ("Chebyshev with non-negative weights is non-decreasing in each return"
           if isinstance(utility, Chebyshev)
           else "the utility is declared non-decreasing in each return, and was checked on "
                "the box its points span")
    over = ("the deterministic stationary policies of the estimated model P̂ (their expected "
            "returns)" if stochastic else "the deterministic paths of the stored graph")
    return (f"optimal for the utility over {over}: {why}, so some best one is Pareto-optimal, "
            f"and the utility was maximised over the exact Pareto front ({len(front.points)} "
            f"points) — {front.guarantee}")

