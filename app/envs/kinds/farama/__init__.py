"""``gymnasium`` and ``mo-gymnasium``: a registered env by id
(:mod:`app.envs.kinds.farama.importer`).

``{"id": "deep-sea-treasure-v0", "kwargs": {...}, "seed": 0}``: ``kwargs`` go to
``gymnasium.make``; ``seed`` seeds the reset whose observation is the start state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.envs.codec import Codec
from app.envs.registry import BuiltEnv, EnvKind, register


@dataclass(frozen=True)
class FaramaParams:
    id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    seed: int = 0


class FaramaKind(EnvKind[FaramaParams]):
    params_type = FaramaParams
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


register(FaramaKind("gymnasium", mo=False))
register(FaramaKind("mo-gymnasium", mo=True))
