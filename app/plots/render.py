"""Drawing a Grid World path as a PNG for a person to look at (as text:
:mod:`app.envs.kinds.grid.picture`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from app.envs.kinds.grid.model import cell_of
from app.envs.kinds.grid.picture import golds as gold_cells


def grid_png(size: int, states: Sequence[int], path: Path, title: str) -> Path:
    """Save a picture of the grid, its golds and the path."""
    cells = [cell_of(s, size) for s in states]
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=120)
    ax.set_xlim(-0.5, size - 0.5)
    ax.set_ylim(size - 0.5, -0.5)
    ax.set_xticks(range(size))
    ax.set_yticks(range(size))
    ax.set_xticks([x - 0.5 for x in range(size + 1)], minor=True)
    ax.set_yticks([y - 0.5 for y in range(size + 1)], minor=True)
    ax.grid(which="minor", color="#cccccc", linewidth=0.8)
    ax.tick_params(which="minor", length=0)
    golds = sorted(gold_cells(size))
    taken = set(cells)
    ax.scatter([c for _, c in golds], [r for r, _ in golds], s=260, marker="o",
               c=["#f2b705" if g in taken else "#f7e3a1" for g in golds], edgecolors="#a07800",
               zorder=2, label="gold (filled: collected)")
    ax.plot([c for _, c in cells], [r for r, _ in cells], color="#c0392b", linewidth=2.5,
            marker=".", markersize=8, zorder=3, label="composed path")
    ax.text(0, 0, "S", ha="center", va="center", fontsize=13, weight="bold", zorder=4)
    ax.text(size - 1, size - 1, "T", ha="center", va="center", fontsize=13, weight="bold",
            zorder=4)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
