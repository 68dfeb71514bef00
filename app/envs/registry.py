"""The env registry: one place per env kind (Gymnasium's ``register``/``make`` is the model).

An env kind (``grid``, ``query``, ``gymnasium``, ``mo-gymnasium``) is an :class:`EnvKind`: a
frozen params dataclass, how to build the env's full model (:class:`~app.core.mdp.TabularMDP`,
whose ``goals``, ``horizon`` and reward tables are the kind's defaults and reward
components) and the codec between its observations and qstore's state ids. Each kind is one
module of :mod:`app.envs.kinds`, which registers itself when imported; :func:`get_kind` imports
them all on first use, so adding a kind is adding one module there (and its test).

Everything that builds a known env — the CLI, ``POST /envs``, the compose simulator, the
Q-table upload, DQN, the experiments — goes through :func:`build`, which caches the last
builds by kind and params.
"""

from __future__ import annotations

import difflib
import importlib
import json
import logging
import pkgutil
import threading
import time
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Literal, TypeVar

from pydantic import TypeAdapter, ValidationError

from app.core.mdp import EnvModel, FloatArray, StochasticMDP, TabularMDP
from app.envs.codec import Codec
from app.envs.options import CliOptions

if TYPE_CHECKING:
    import gymnasium

log = logging.getLogger(__name__)


class EnvBuildError(ValueError):
    """An env that cannot be built; the API answers 422 with ``extra`` as problem members."""

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.extra = extra


class MissingExtra(EnvBuildError):
    """The kind needs an optional extra that is not installed."""


class StochasticDynamics(EnvBuildError):
    """A stochastic env where a deterministic model is needed."""


@dataclass(frozen=True)
class BuiltEnv:
    """An env's full model and its codec."""

    model: EnvModel
    codec: Codec

    @property
    def stochastic(self) -> bool:
        return isinstance(self.model, StochasticMDP)

    @property
    def dynamics(self) -> Literal["deterministic", "stochastic"]:
        """The env's ``dynamics`` as ``POST /envs`` stores it."""
        return "stochastic" if self.stochastic else "deterministic"

    @property
    def mdp(self) -> TabularMDP:
        """The deterministic model (``next_state[s, a]``); a stochastic env has none:
        :class:`StochasticDynamics`. What serves both reads :attr:`model` or :attr:`outcomes`."""
        if isinstance(self.model, StochasticMDP):
            raise StochasticDynamics(
                f"env {self.model.name} is stochastic (up to {self.model.max_successors} "
                "successors per state-action pair): this needs one next state per action",
                dynamics="stochastic")
        return self.model

    @property
    def outcomes(self) -> StochasticMDP:
        """The model as outcomes ``(s', P, r)`` per ``(s, a)``, whatever its dynamics."""
        if isinstance(self.model, StochasticMDP):
            return self.model
        return StochasticMDP.from_tabular(self.model)

    @property
    def reward_names(self) -> tuple[str, ...]:
        """The reward components (the MDP's tasks), in order."""
        return self.model.tasks

    def observation(self, state: int) -> Any:
        """A state's observation as plain JSON."""
        return self.codec.decode_json(state)


P = TypeVar("P")


class EnvKind(ABC, Generic[P]):
    """How one kind of env is built. ``Params`` is a frozen dataclass of its settings."""

    name: ClassVar[str]
    params_type: type[P]
    local_files: ClassVar[frozenset[str]] = frozenset()
    """Settings that name a file on the machine that builds the env: the service never reads
    them for a request (:func:`server_refuses`)."""
    derived: ClassVar[frozenset[str]] = frozenset()
    """Keys a built env's ``params`` report beside the settings (counts, digests): accepted,
    and ignored, when the stored params are read back."""
    cli: ClassVar[CliOptions | None] = None
    """Its options of ``qstore train --env`` (:mod:`app.envs.options`); none: it is built
    from its default params there."""

    def parse(self, params: Mapping[str, Any] | None) -> P:
        """The settings from JSON (unknown keys, wrong types: :class:`EnvBuildError`)."""
        given = dict(params or {})
        names = {f.name for f in fields(self.params_type)}  # type: ignore[arg-type]
        unknown = sorted(set(given) - names - self.derived)
        if unknown:
            raise EnvBuildError(
                f"an env of kind {self.name!r} has no setting {unknown[0]!r}; it has "
                f"{', '.join(sorted(names))}", field=f"params.{unknown[0]}")
        settings = {k: v for k, v in given.items() if k in names}
        try:
            # strict JSON validation: 8 is a size, "8" is not; a JSON array is a tuple
            parsed: P = _adapter(self.params_type).validate_json(
                json.dumps(settings, default=str), strict=True)
            return parsed
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            raise EnvBuildError(f"bad params for an env of kind {self.name!r}: {where}: "
                                f"{first['msg']}", field=f"params.{where}") from exc
        except (TypeError, ValueError) as exc:  # the dataclass's own checks
            raise EnvBuildError(f"bad params for an env of kind {self.name!r}: {exc}",
                                field="params") from exc

    @abstractmethod
    def build(self, params: P, max_states: int | None = None) -> BuiltEnv:
        """The env's model and codec; :class:`EnvBuildError` if it cannot be built, and
        :class:`TooManyStates` past ``max_states`` states."""

    def codec(self, params: P) -> Codec:
        """The env's codec; kinds whose model is slow to build give it without building."""
        return self.build(params).codec

    def state_features(self, mdp: EnvModel, cache_dir: str | Path | None = None
                       ) -> FloatArray | None:
        """``[n_states, d]``: a vector per state for a neural network's input (DQN's
        ``embedding`` observation), or ``None`` where the kind has none."""
        del mdp, cache_dir
        return None

    # what the command line and the recorder need of a kind, from the env's stored params
    # (``GET /envs/{name}``'s, derived keys included), so that none of them names a kind

    def describe(self, params: Mapping[str, Any]) -> str:
        """The env's params as ``qstore env show`` prints them after the kind: its settings
        as JSON."""
        return json.dumps({k: v for k, v in params.items() if v is not None},
                          separators=(",", ":"))

    def text_picture(self, params: Mapping[str, Any], states: Sequence[int]) -> str | None:
        """A path through the env (its states in order) drawn as text under ``qstore
        compose``'s summary, or ``None`` where the kind draws none."""
        del params, states
        return None

    def gym_env(self, params: Mapping[str, Any]) -> gymnasium.Env[Any, Any] | None:
        """The Gymnasium env ``qstore record`` runs, where the kind has its own (one imported
        by id); ``None``: the recorder steps the model :func:`build` makes."""
        del params
        return None


_ADAPTERS: dict[type[Any], TypeAdapter[Any]] = {}


def _adapter(params_type: type[P]) -> TypeAdapter[P]:
    adapter = _ADAPTERS.get(params_type)
    if adapter is None:
        adapter = _ADAPTERS[params_type] = TypeAdapter(params_type)
    return adapter


class TooManyStates(EnvBuildError):
    """An enumeration passed ``QSTORE_MAX_ENV_STATES``."""


_KINDS: dict[str, EnvKind[Any]] = {}
_loaded = False


def register(kind: EnvKind[Any]) -> EnvKind[Any]:
    """Add a kind (each module of :mod:`app.envs.kinds` calls this once)."""
    if kind.name in _KINDS:
        raise ValueError(f"an env kind {kind.name!r} is already registered")
    _KINDS[kind.name] = kind
    return kind


def _load() -> None:
    global _loaded
    if _loaded:
        return
    from app.envs import kinds

    for info in pkgutil.iter_modules(kinds.__path__):
        importlib.import_module(f"{kinds.__name__}.{info.name}")
    _loaded = True


def kind_names() -> tuple[str, ...]:
    _load()
    return tuple(sorted(_KINDS))


def is_known(kind: str | None) -> bool:
    return kind is not None and kind in kind_names()


def get_kind(name: str) -> EnvKind[Any]:
    _load()
    kind = _KINDS.get(name)
    if kind is None:
        close = difflib.get_close_matches(name, list(_KINDS), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise EnvBuildError(f"no env kind {name!r}{hint}; the kinds are "
                            f"{', '.join(sorted(_KINDS))}", field="kind")
    return kind


def server_refuses(kind: str, params: Mapping[str, Any] | None) -> str | None:
    """Why the service does not build this env itself (a setting naming a local file), or
    ``None``: a request must not make the server read its files."""
    named = sorted(k for k in get_kind(kind).local_files if (params or {}).get(k) is not None)
    if not named:
        return None
    return (f"the setting {named[0]!r} names a file, which the service does not read for a "
            "request: register the env with its n_states and n_actions (as `qstore train` "
            "does)")


def canonical(params: Any) -> str:
    """A params dataclass (or mapping) as the JSON that keys the build cache."""
    value = asdict(params) if hasattr(params, "__dataclass_fields__") else params
    return json.dumps(value, sort_keys=True, default=str)


MAX_CACHED_BUILDS = 16
"""Builds kept, least recently used dropped first."""
_builds: OrderedDict[tuple[str, str], BuiltEnv] = OrderedDict()
_builds_lock = threading.Lock()


def build(kind: str, params: Mapping[str, Any] | None = None,
          max_states: int | None = None) -> BuiltEnv:
    """Build an env of a registered kind from JSON params (cached by kind and params: a build
    that fits ``max_states`` is served to every later caller whose cap it also fits, so that a
    compose on an env ``POST /envs`` imported under ``QSTORE_MAX_ENV_STATES`` reuses that
    import rather than enumerating the env again under its own size as the cap)."""
    env_kind = get_kind(kind)
    parsed = env_kind.parse(params)
    key = (kind, canonical(parsed))
    with _builds_lock:
        built = _builds.get(key)
        if built is not None and (max_states is None or built.model.n_states <= max_states):
            _builds.move_to_end(key)
            return built
    t0 = time.perf_counter()
    log.info("building env %s %s (up to %s states)", kind, key[1],
             "any number of" if max_states is None else max_states)
    built = env_kind.build(parsed, max_states)
    log.info("built env %s %s: %d states × %d actions in %.1f s", kind, key[1],
             built.model.n_states, built.model.n_actions, time.perf_counter() - t0)
    with _builds_lock:
        _builds[key] = built
        _builds.move_to_end(key)
        while len(_builds) > MAX_CACHED_BUILDS:
            _builds.popitem(last=False)
    return built


def codec(kind: str, params: Mapping[str, Any] | None = None) -> Codec:
    """The codec of an env of a registered kind (cached)."""
    return _codec(kind, canonical(get_kind(kind).parse(params)))


@lru_cache(maxsize=64)
def _codec(kind: str, params_json: str) -> Codec:
    env_kind = get_kind(kind)
    return env_kind.codec(env_kind.parse(json.loads(params_json)))


