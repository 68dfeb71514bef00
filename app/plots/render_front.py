"""Pictures of a front: 2 objectives a scatter, 3 a 3-D scatter, more parallel coordinates;
the points of the convex coverage set marked in each."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from app.core.graph import FloatArray
from app.solvers.fronts.convex import convex_indices


def front_png(points: FloatArray, names: Sequence[str], path: Path, title: str) -> Path:
    """Draw ``points`` (rows: return vectors) to ``path``; the CCS's points are filled."""
    m = points.shape[1]
    in_ccs = np.zeros(len(points), dtype=bool)
    in_ccs[convex_indices(points)] = True
    # a convex front holds only CCS points: no legend entry for the hollow ones it lacks
    hollow = "Pareto, not in the CCS" if not in_ccs.all() else None
    fig = plt.figure(figsize=(6.4, 4.8) if m < 4 else (1.6 * m + 2, 4.8))
    if m == 2:
        ax = fig.add_subplot()
        order = np.argsort(points[:, 0])
        ax.plot(points[order, 0], points[order, 1], color="0.8", lw=1, zorder=1)
        ax.scatter(points[~in_ccs, 0], points[~in_ccs, 1], facecolors="none",
                   edgecolors="tab:blue", s=40, label=hollow, zorder=2)
        ax.scatter(points[in_ccs, 0], points[in_ccs, 1], color="tab:red", s=40,
                   label="convex coverage set", zorder=3)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.grid(alpha=0.3)
    elif m == 3:
        ax = fig.add_subplot(projection="3d")
        ax.scatter(*points[~in_ccs].T, facecolors="none", edgecolors="tab:blue", s=30,
                   label=hollow)
        ax.scatter(*points[in_ccs].T, color="tab:red", s=30, label="convex coverage set")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_zlabel(names[2])
    else:
        ax = fig.add_subplot()
        lo, hi = points.min(axis=0), points.max(axis=0)
        scaled = (points - lo) / np.where(hi > lo, hi - lo, 1.0)
        xs = np.arange(m)
        for row, ccs in zip(scaled, in_ccs, strict=True):
            ax.plot(xs, row, color="tab:red" if ccs else "tab:blue", alpha=0.8 if ccs else 0.4,
                    lw=1.5 if ccs else 1.0)
        ax.plot([], [], color="tab:red", label="convex coverage set")
        ax.plot([], [], color="tab:blue", alpha=0.4, label=hollow)
        ax.set_xticks(xs, [f"{n}\n[{a:.3g}, {b:.3g}]" for n, a, b in zip(names, lo, hi,
                                                                          strict=True)])
        ax.set_ylabel("return, scaled to each objective's range")
        ax.grid(alpha=0.3, axis="x")
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
