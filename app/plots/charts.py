"""The line charts of the experiments: one figure at one resolution, and the finish they share
(labels, grid and legend, then the PNG). Imported only where a chart is drawn (matplotlib is
slow to import, and the service draws none)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def new_chart(width: float = 6.4, height: float = 4.2) -> tuple[Figure, Axes]:
    """A figure of one axes, ``width`` × ``height`` inches at 110 dpi."""
    fig, ax = plt.subplots(figsize=(width, height), dpi=110)
    return fig, ax


def save_line_chart(fig: Figure, ax: Axes, path: Path, xlabel: str, ylabel: str, title: str,
                    legend_size: float = 8, legend_columns: int = 1) -> None:
    """Label, grid and legend ``ax``, write ``fig`` to ``path`` and free it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size, ncol=legend_columns)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
