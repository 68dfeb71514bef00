"""``grid``: the paper's Grid World (:mod:`app.envs.kinds.grid.model`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.core.mdp import EnvModel, FloatArray
from app.envs.codec import Codec, DiscreteCodec
from app.envs.kinds.grid.cli import OPTIONS
from app.envs.kinds.grid.model import make_grid, slippery
from app.envs.registry import BuiltEnv, EnvBuildError, EnvKind, TooManyStates, register


@dataclass(frozen=True)
class GridParams:
    size: int = 8
    moves: int = 2
    hazard_seed: int = 0
    hazard_density: float = 0.2
    slip: float = 0.0
    """The probability a move goes sideways (:func:`app.envs.kinds.grid.model.slippery`);
    0: deterministic."""


class GridKind(EnvKind[GridParams]):
    name = "grid"
    params_type = GridParams
    cli = OPTIONS

    @staticmethod
    def _n_states(params: GridParams) -> int:
        return params.size**2 * (2 ** max(params.size - 2, 0) if params.moves == 4 else 1)

    def codec(self, params: GridParams) -> Codec:
        # from the params alone: a grid's state id is its observation, and building a grid the
        # params oversize (a 4-state env posing as size 3000) would cost gigabytes
        return DiscreteCodec(self._n_states(params))

    def build(self, params: GridParams, max_states: int | None = None) -> BuiltEnv:
        n_states = self._n_states(params)
        if max_states is not None and n_states > max_states:
            raise TooManyStates(
                f"a {params.size}×{params.size} grid with {params.moves} moves has {n_states} "
                f"states, more than this server's limit of {max_states} "
                "(QSTORE_MAX_ENV_STATES)", limit="max_env_states", field="params.size")
        try:
            mdp = make_grid(params.size, moves=params.moves, hazard_seed=params.hazard_seed,
                            hazard_density=params.hazard_density)
            model = slippery(mdp, params.slip) if params.slip != 0.0 else mdp
        except ValueError as exc:
            raise EnvBuildError(f"bad grid: {exc}", field="params") from exc
        # a state id is the observation, as the env over the model returns it
        return BuiltEnv(model, DiscreteCodec(mdp.n_states))

    def state_features(self, mdp: EnvModel, cache_dir: str | Path | None = None
                       ) -> FloatArray:
        """``(row, col) / (W−1)`` and a bit per collected gold."""
        size = int(mdp.params["size"])
        n_cells = size * size
        state = np.arange(mdp.n_states, dtype=np.int64)
        row, col = np.divmod(state % n_cells, size)
        mask = state // n_cells
        n_bits = max(int(mask.max()).bit_length(), 0)
        bits = (mask[:, None] >> np.arange(n_bits, dtype=np.int64)[None, :]) & 1
        scale = max(size - 1, 1)
        return np.column_stack([row / scale, col / scale, bits]).astype(np.float64)


    def text_picture(self, params: Mapping[str, Any], states: Sequence[int]) -> str | None:
        """The grid with the path drawn (:func:`app.envs.kinds.grid.picture.grid_text`)."""
        size = params.get("size")
        if not isinstance(size, int):
            return None
        from app.envs.kinds.grid.picture import grid_text

        return grid_text(size, states)


register(GridKind())
