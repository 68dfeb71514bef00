"""``gymnasium`` and ``mo-gymnasium``: a registered env by id
(:mod:`app.envs.kinds.farama.importer`).

``{"id": "deep-sea-treasure-v0", "kwargs": {...}, "seed": 0}``: ``kwargs`` go to
``gymnasium.make``; ``seed`` seeds the reset whose observation is the start state.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from app.envs.codec import Codec
from app.envs.kinds.farama.cli import OPTIONS
from app.envs.registry import BuiltEnv, EnvKind, register

if TYPE_CHECKING:
    import gymnasium


@dataclass(frozen=True)
class FaramaParams:
    id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    seed: int = 0


class FaramaKind(EnvKind[FaramaParams]):
    params_type = FaramaParams
    cli = OPTIONS
    derived = frozenset({"method", "reachable_states", "observation_space"})

    def __init__(self, name: str, mo: bool) -> None:
        self.name = name  # type: ignore[misc]
        self.mo = mo

    def build(self, params: FaramaParams, max_states: int | None = None) -> BuiltEnv:
        from app.envs.kinds.farama.importer import import_env

        built, _ = import_env(params.id, params.kwargs, params.seed, self.mo, max_states,
                              self.name)
        return built

    def codec(self, params: FaramaParams) -> Codec:
        from app.envs.kinds.farama.importer import env_codec, make_env

        env = make_env(params.id, params.kwargs, self.mo)
        try:
            return env_codec(env)
        finally:
            env.close()

    def describe(self, params: Mapping[str, Any]) -> str:
        """Its id, and its ``gymnasium.make`` kwargs where it has any."""
        kwargs = params.get("kwargs")
        return " ".join([str(params.get("id", "")),
                         *([json.dumps(kwargs, separators=(",", ":"))] if kwargs else [])])

    def gym_env(self, params: Mapping[str, Any]) -> gymnasium.Env[Any, Any]:
        """The env it was imported from, made again by its id."""
        from app.envs.kinds.farama.importer import make_env

        made: gymnasium.Env[Any, Any] = make_env(params["id"], params.get("kwargs") or {},
                                                 self.mo)
        return made


register(FaramaKind("gymnasium", mo=False))
register(FaramaKind("mo-gymnasium", mo=True))
