"""Quality measures of a front, as morl-baselines reports them.

- Hypervolume from a reference point, by pymoo's ``HV`` (the extra ``fronts``): the volume
  the front dominates above the point; objectives are maximised, so pymoo (which minimises)
  gets both negated, as morl-baselines does. Default reference: one below the front's worst
  value on every objective.
- EUM (Zintgraf et al. 2015): the mean over weight vectors ``w`` of ``max_p w·p``, over the
  same 50 weight vectors morl-baselines uses (pymoo's Riesz s-energy directions, seed 42;
  shipped in ``data/eum_weights.json``, for 2–8 objectives, since pymoo takes tens of seconds
  to compute them).
- Sparsity (PGMORL): per objective, the sum of squared gaps between consecutive sorted
  values, summed over objectives and divided by ``|front| − 1``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from app.core.graph import FloatArray

WEIGHTS_FILE = Path(__file__).resolve().parent / "data" / "eum_weights.json"


@dataclass(frozen=True)
class FrontMetrics:
    hypervolume: float | None
    """``None`` without pymoo (the extra ``fronts``)."""
    ref_point: tuple[float, ...]
    eum: float | None
    """``None`` for more objectives than weight sets are shipped for."""
    eum_weights: int
    sparsity: float
    note: str | None = None


@lru_cache(maxsize=1)
def _weight_sets() -> dict[int, FloatArray]:
    data = json.loads(WEIGHTS_FILE.read_text())
    return {int(dim): np.asarray(w, dtype=np.float64) for dim, w in data["weights"].items()}


def eum_weights(dim: int) -> FloatArray | None:
    """The weight vectors EUM averages over for ``dim`` objectives, ``None`` if not shipped."""
    return _weight_sets().get(dim)


def default_ref_point(points: FloatArray) -> FloatArray:
    ref: FloatArray = points.min(axis=0) - 1.0
    return ref


def hypervolume(points: FloatArray, ref_point: FloatArray) -> float | None:
    try:
        from pymoo.indicators.hv import HV
    except ImportError:
        return None
    return float(HV(ref_point=-ref_point)(-points))


def eum(points: FloatArray, weights: FloatArray) -> float:
    return float((weights @ points.T).max(axis=1).mean())


def sparsity(points: FloatArray) -> float:
    if len(points) < 2:
        return 0.0
    gaps = np.diff(np.sort(points, axis=0), axis=0)
    return float((gaps**2).sum() / (len(points) - 1))


def front_metrics(points: FloatArray, ref_point: FloatArray | None = None) -> FrontMetrics:
    """Hypervolume, EUM and sparsity of ``points`` (rows: return vectors, maximised)."""
    ref = default_ref_point(points) if ref_point is None else ref_point
    hv = hypervolume(points, ref)
    weights = eum_weights(points.shape[1])
    notes = []
    if hv is None:
        notes.append('hypervolume needs pymoo: pip install -e ".[fronts]"')
    if weights is None:
        notes.append(f"EUM weights are shipped for 2–8 objectives, not {points.shape[1]}")
    return FrontMetrics(
        hypervolume=hv,
        ref_point=tuple(ref.tolist()),
        eum=None if weights is None else eum(points, weights),
        eum_weights=0 if weights is None else len(weights),
        sparsity=sparsity(points),
        note="; ".join(notes) or None,
    )
