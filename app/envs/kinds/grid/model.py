"""Grid World (paper §5.1.1, as its code defines it), with the history a task needs in the state.

W×W cells, start (0, 0), target (W−1, W−1), golds on the diagonal (i, i) for i = 1..W−2.
With ``moves=2`` (right, down: the paper's default) no cell is visited twice, so a state is a
cell and the graph is a DAG. With ``moves=4`` a cell can be revisited, so a state is
``(cell, golds collected so far)`` — the reward of ``gold`` stays a function of ``(s, a, s')``.

Tasks (a reward on each move; entering the target ends the episode):

- ``path``: ``dis(s) − dis(s')`` in Manhattan distance to the target, 100 on entering it.
- ``gold``: +1 for each gold not yet collected on entering it, 100 on entering the target.
- ``hazard``: −5 on entering a hazard cell (a seeded random fifth of the cells).
- ``step-cost``: −1 on every move.

The combined optimum of ``path + gold`` from (0, 0) with right/down moves is 3W + 195: every
move is one closer (2W − 3 moves before the last, which earns 100), and a staircase along the
diagonal collects all W − 2 golds before its 100.

With a ``slip`` probability (:func:`slippery`) a move goes sideways instead: right ↔ down
with two moves (the grid stays a DAG), each perpendicular move with ``slip / 2`` with four
(FrozenLake's rule); a sideways move that would leave the grid is not taken (its share stays
with the intended move, so an edge cell never becomes a self-loop). Every task's reward is a
function of the cell moved from and the state entered, so it is the outcome's ``r(s, a, s')``.
"""

from __future__ import annotations

import numpy as np

from app.core.mdp import FloatArray, IntArray, StochasticMDP, TabularMDP

TARGET_BONUS = 100.0
HAZARD_PENALTY = -5.0
MAX_SIZE_FOUR_MOVES = 12
"""With four moves the state carries a bit per gold: 144 · 2^10 states at W = 12."""

_MOVES = {"right": (0, 1), "down": (1, 0), "left": (0, -1), "up": (-1, 0)}


def default_horizon(size: int) -> int:
    """The paper's code caps an episode at 100 steps; a large grid needs room to cross."""
    return max(100, 4 * size)


def make_grid(
    size: int,
    moves: int = 2,
    hazard_seed: int = 0,
    hazard_density: float = 0.2,
    horizon: int | None = None,
) -> TabularMDP:
    """Build the full model of a ``size``×``size`` Grid World."""
    if size < 2:
        raise ValueError("grid size must be at least 2")
    if moves not in (2, 4):
        raise ValueError("moves must be 2 (right, down) or 4 (right, down, left, up)")
    if moves == 4 and size > MAX_SIZE_FOUR_MOVES:
        raise ValueError(
            f"with four moves a state carries the collected golds; size ≤ {MAX_SIZE_FOUR_MOVES}"
        )
    if not 0.0 <= hazard_density < 1.0:
        raise ValueError("hazard_density must be in [0, 1)")
    names = tuple(_MOVES)[:moves]
    n_cells = size * size
    target = n_cells - 1
    cells = np.arange(n_cells, dtype=np.int64)
    row, col = np.divmod(cells, size)
    dist = (size - 1 - row) + (size - 1 - col)
    gold_index = np.full(n_cells, -1, dtype=np.int64)  # bit of the gold at each cell
    diag = np.arange(1, size - 1)
    gold_index[diag * size + diag] = diag - 1
    rng = np.random.default_rng(hazard_seed)
    hazard = rng.random(n_cells) < hazard_density
    hazard[[0, target]] = False
    hazard[gold_index >= 0] = False

    n_golds = max(size - 2, 0)
    n_masks = 2**n_golds if moves == 4 else 1
    n_states = n_masks * n_cells
    state = np.arange(n_states, dtype=np.int64)
    cell = state % n_cells
    mask = state // n_cells

    next_state = np.full((n_states, moves), -1, dtype=np.int64)
    rewards: dict[str, FloatArray] = {
        t: np.zeros((n_states, moves), dtype=np.float64)
        for t in ("path", "gold", "hazard", "step-cost")
    }
    for a, name in enumerate(names):
        dr, dc = _MOVES[name]
        r2, c2 = row[cell] + dr, col[cell] + dc
        ok = (r2 >= 0) & (r2 < size) & (c2 >= 0) & (c2 < size) & (cell != target)
        cell2 = np.where(ok, r2 * size + c2, 0)
        bit = gold_index[cell2]
        is_gold = ok & (bit >= 0)
        new_gold = is_gold & ((mask >> np.maximum(bit, 0)) & 1 == 0)
        # With right/down moves no cell is entered twice: the mask stays 0 and unneeded.
        mask2 = np.where(is_gold, mask | (1 << np.maximum(bit, 0)), mask) if moves == 4 else mask
        next_state[:, a] = np.where(ok, mask2 * n_cells + cell2, -1)
        at_target = ok & (cell2 == target)
        step = np.where(ok, 1.0, 0.0)
        rewards["path"][:, a] = np.where(
            at_target, TARGET_BONUS, step * (dist[cell] - dist[cell2])
        )
        rewards["gold"][:, a] = np.where(at_target, TARGET_BONUS, np.where(new_gold, 1.0, 0.0))
        rewards["hazard"][:, a] = np.where(ok & hazard[cell2], HAZARD_PENALTY, 0.0)
        rewards["step-cost"][:, a] = -step
    goals: IntArray = np.arange(n_masks, dtype=np.int64) * n_cells + target
    return TabularMDP(
        name=grid_name(size, moves),
        kind="grid",
        next_state=next_state,
        rewards=rewards,
        start=0,
        goals=goals,
        horizon=horizon if horizon is not None else default_horizon(size),
        action_names=names,
        params={
            "size": size,
            "moves": moves,
            "hazard_seed": hazard_seed,
            "hazard_density": hazard_density,
        },
    )


def grid_name(size: int, moves: int = 2, slip: float = 0.0) -> str:
    """The env name workers register a grid under: ``grid-8``, ``grid-8-m4``,
    ``grid-8-slip0.1``."""
    name = f"grid-{size}" if moves == 2 else f"grid-{size}-m{moves}"
    return f"{name}-slip{slip:g}" if slip > 0 else name


_SIDEWAYS = {"right": ("down", "up"), "down": ("right", "left"), "left": ("down", "up"),
             "up": ("right", "left")}


def slippery(mdp: TabularMDP, slip: float) -> StochasticMDP:
    """The grid ``mdp`` with each move going sideways with probability ``slip`` (module
    docstring): the outcomes of ``(s, a)`` are the deterministic moves ``b`` it may turn into,
    each with ``b``'s next state and rewards."""
    if not 0.0 < slip < 1.0:
        raise ValueError(f"slip must be in [0, 1) (0: deterministic), got {slip!r}")
    names = mdp.action_names
    valid = mdp.valid
    src, act, turn, weight = [], [], [], []
    for a, name in enumerate(names):
        sideways = [names.index(b) for b in _SIDEWAYS[name] if b in names]
        share = slip / len(sideways)
        kept = np.where(valid[:, a], 1.0, 0.0)
        for b in sideways:
            taken = valid[:, a] & valid[:, b]
            kept -= np.where(taken, share, 0.0)
            states = np.flatnonzero(taken)
            src.append(states)
            act.append(np.full(len(states), a))
            turn.append(np.full(len(states), b))
            weight.append(np.full(len(states), share))
        states = np.flatnonzero(valid[:, a])
        src.append(states)
        act.append(np.full(len(states), a))
        turn.append(np.full(len(states), a))
        weight.append(kept[states])
    s, taken_a, turned = (np.concatenate(x).astype(np.int64) for x in (src, act, turn))
    return StochasticMDP.from_outcomes(
        name=grid_name(int(mdp.params["size"]), len(names), slip), kind=mdp.kind,
        n_states=mdp.n_states, action_names=names, src=s, action=taken_a,
        dst=mdp.next_state[s, turned],
        prob=np.concatenate(weight), rewards={t: r[s, turned] for t, r in mdp.rewards.items()},
        start=mdp.start, goals=mdp.goals, horizon=mdp.horizon,
        params={**mdp.params, "slip": slip})


def cell_of(state: int, size: int) -> tuple[int, int]:
    """``(row, col)`` of a state of either grid."""
    r, c = divmod(state % (size * size), size)
    return r, c
