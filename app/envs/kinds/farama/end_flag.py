"""An env whose observation does not say whether the episode ended, made Markov for qstore.

MO-Gymnasium's resource-gathering ends an episode when an enemy attacks (one time in ten on an
enemy's cell) and leaves the agent on that cell: surviving and being killed there give the same
observation, with different rewards and one of them terminal, so no model keyed by the
observation can hold both — and entering home (the start) ends the episode too, which would
make the start a goal. :class:`EndFlag` appends ``terminated`` (0 or 1) to every observation:
the cell where the agent died is then its own (absorbing) state, and so is home on return.
Needs gymnasium (the extra ``gym``).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces


class EndFlag(gymnasium.Wrapper[Any, Any, Any, Any]):
    """Observations ``[*obs, terminated]`` over an env with a flat integer ``Box`` space."""

    def __init__(self, env: gymnasium.Env[Any, Any]) -> None:
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, spaces.Box) and len(box.shape) == 1
        self.observation_space = spaces.Box(np.append(box.low, 0).astype(box.dtype),
                                            np.append(box.high, 1).astype(box.dtype),
                                            (box.shape[0] + 1,), box.dtype)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return flagged(obs, False), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return flagged(obs, terminated), reward, terminated, truncated, info


def flagged(obs: Any, terminated: bool) -> Any:
    """An observation with the end flag appended, in its own dtype."""
    arr = np.asarray(obs)
    return np.append(arr, np.asarray(int(terminated), dtype=arr.dtype))
