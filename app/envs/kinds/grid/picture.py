"""A Grid World path as text for the terminal (``qstore compose``, ``qstore demo``)."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

from app.envs.kinds.grid.model import cell_of

_ARROWS = {(0, 1): "→", (1, 0): "↓", (0, -1): "←", (-1, 0): "↑"}


def golds(size: int) -> set[tuple[int, int]]:
    """The gold cells, on the diagonal (:mod:`app.envs.kinds.grid.model`)."""
    return {(i, i) for i in range(1, size - 1)}


def grid_text(size: int, states: Sequence[int]) -> str:
    """The grid with the path drawn: S start, T target, G gold, $ gold collected, arrows."""
    cells = [cell_of(s, size) for s in states]
    moves = {a: (b[0] - a[0], b[1] - a[1]) for a, b in pairwise(cells)}
    gold = golds(size)
    rows = []
    for r in range(size):
        line = []
        for c in range(size):
            here = (r, c)
            if here == (0, 0):
                ch = "S"
            elif here == (size - 1, size - 1):
                ch = "T"
            elif here in gold:
                ch = "$" if here in moves else "G"
            elif here in moves:
                ch = _ARROWS[moves[here]]
            else:
                ch = "·"
            line.append(ch)
        rows.append(" ".join(line))
    return "\n".join(rows)
