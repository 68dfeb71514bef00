"""Observation codecs: an env's observations ↔ qstore's integer state ids.

qstore numbers an env's states ``0..size-1``. A codec maps the observations of a Gymnasium
observation space onto those ids and back, one-to-one:

- ``Discrete(n, start)``: ``id = obs − start``;
- ``MultiDiscrete``, ``Tuple`` of encodable spaces, and ``Box`` of an integer dtype with finite
  bounds: mixed-radix ids, the first element the most significant (``numpy.ravel_multi_index``
  order, so a ``[row, col]`` observation gets ``row · n_cols + col``).

Anything else (a float ``Box``, ``Dict``, ``Text``, an unbounded or too large space) raises
:class:`UnsupportedSpace` naming the space. An observation a codec cannot encode (out of
bounds, the wrong shape, not an integer) raises :class:`ObservationError`.

The codecs take only the space: this module never imports gymnasium, so the core runs
without it; :func:`codec_for_space` reads a space by its class name and attributes.
"""

from __future__ import annotations

import numbers
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAX_IDS = 2**63 - 1
"""State ids are BIGINTs: a space with more observations than this has no codec."""

Json = int | float | list[Any]
IntArray = np.ndarray[Any, np.dtype[np.int64]]


def _empty() -> IntArray:
    return np.zeros(0, dtype=np.int64)


class UnsupportedSpace(ValueError):
    """The observation space has no codec (continuous, unbounded, a dict, text, too large)."""


class ObservationError(ValueError):
    """An observation the codec cannot encode (out of bounds, the wrong shape, not integral)."""


class Codec(ABC):
    """A one-to-one map between a space's observations and the ids ``0..size-1``."""

    @property
    @abstractmethod
    def size(self) -> int:
        """How many ids (observations) there are."""

    @abstractmethod
    def encode(self, obs: Any) -> int:
        """The id of an observation; :class:`ObservationError` if it is not one of the space."""

    @abstractmethod
    def decode(self, state: int) -> Any:
        """The observation of an id, as the env returns it."""

    @abstractmethod
    def to_json(self, obs: Any) -> Json:
        """An observation as plain JSON: ints, floats and lists of them."""

    @abstractmethod
    def describe(self) -> str:
        """The space, for messages: ``Discrete(16)``, ``Box(int32, (2,), [0, 0]..[10, 10])``."""

    def decode_json(self, state: int) -> Json:
        return self.to_json(self.decode(state))

    def _check_id(self, state: int) -> int:
        if isinstance(state, bool) or not isinstance(state, numbers.Integral):
            raise ObservationError(f"a state id is an integer, not {state!r}")
        if not 0 <= int(state) < self.size:
            raise ObservationError(
                f"state id {state} is out of range 0..{self.size - 1} of {self.describe()}")
        return int(state)


def _integer(value: Any, what: str) -> int:
    if isinstance(value, bool | np.bool_):
        raise ObservationError(f"{what} must be an integer, not {value!r}")
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iu":
        return int(value)
    raise ObservationError(f"{what} must be an integer, not {value!r}")


@dataclass(frozen=True)
class DiscreteCodec(Codec):
    """``Discrete(n, start)``: observations ``start..start+n-1``."""

    n: int
    start: int = 0

    def __post_init__(self) -> None:
        if self.n < 1:
            raise UnsupportedSpace(f"Discrete({self.n}) has no observations")
        if self.n > MAX_IDS:
            raise UnsupportedSpace(f"{self.describe()} has more than {MAX_IDS} observations")

    @property
    def size(self) -> int:
        return self.n

    def encode(self, obs: Any) -> int:
        value = _integer(obs, f"an observation of {self.describe()}")
        if not self.start <= value < self.start + self.n:
            raise ObservationError(
                f"observation {value} is outside {self.describe()} "
                f"({self.start}..{self.start + self.n - 1})")
        return value - self.start

    def decode(self, state: int) -> int:
        return self._check_id(state) + self.start

    def to_json(self, obs: Any) -> int:
        return _integer(obs, "an observation")

    def describe(self) -> str:
        if self.start == 0:
            return f"Discrete({self.n})"
        return f"Discrete({self.n}, start={self.start})"


def _radix_size(radices: Sequence[int], what: str) -> int:
    size = 1
    for r in radices:
        size *= int(r)
        if size > MAX_IDS:
            raise UnsupportedSpace(f"{what} has more than {MAX_IDS} observations: too large for "
                                   "integer state ids")
    return size


def _ravel(digits: Sequence[int], radices: Sequence[int]) -> int:
    # Python ints: a product of radices may pass int64 on the way even when the id fits.
    state = 0
    for d, r in zip(digits, radices, strict=True):
        state = state * r + d
    return state


def _unravel(state: int, radices: Sequence[int]) -> list[int]:
    digits = [0] * len(radices)
    for i in range(len(radices) - 1, -1, -1):
        state, digits[i] = divmod(state, radices[i])
    return digits


@dataclass(frozen=True)
class ArrayCodec(Codec):
    """An integer array with per-element bounds ``low..high`` (``MultiDiscrete``: ``low`` is
    ``start``, ``high`` is ``start + nvec − 1``; an integer ``Box``: its bounds)."""

    space: str
    """``MultiDiscrete`` or ``Box``, for messages."""
    low: tuple[int, ...]
    high: tuple[int, ...]
    shape: tuple[int, ...]
    dtype: str

    def __post_init__(self) -> None:
        if any(h < lo for lo, h in zip(self.low, self.high, strict=True)):
            raise UnsupportedSpace(f"{self.describe()} has an element with high < low")
        if not self.low:
            raise UnsupportedSpace(f"{self.describe()} has no elements")
        object.__setattr__(self, "_radices", tuple(h - lo + 1 for lo, h in
                                                   zip(self.low, self.high, strict=True)))
        object.__setattr__(self, "_size", _radix_size(self._radices, self.describe()))
        weights = [1] * len(self._radices)  # row-major place values
        for i in range(len(weights) - 2, -1, -1):
            weights[i] = weights[i + 1] * self._radices[i + 1]
        object.__setattr__(self, "_weights", np.asarray(weights, dtype=np.int64))
        object.__setattr__(self, "_lows", np.asarray(self.low, dtype=np.int64))
        object.__setattr__(self, "_highs", np.asarray(self.high, dtype=np.int64))

    _radices: tuple[int, ...] = field(init=False, repr=False, compare=False, default=())
    _size: int = field(init=False, repr=False, compare=False, default=0)
    _weights: IntArray = field(init=False, repr=False, compare=False, default_factory=_empty)
    _lows: IntArray = field(init=False, repr=False, compare=False, default_factory=_empty)
    _highs: IntArray = field(init=False, repr=False, compare=False, default_factory=_empty)

    @property
    def size(self) -> int:
        return self._size

    def encode(self, obs: Any) -> int:
        try:
            arr = np.asarray(obs)
        except (TypeError, ValueError) as exc:
            raise ObservationError(f"{obs!r} is not an observation of {self.describe()}") from exc
        if arr.shape != self.shape:
            raise ObservationError(f"an observation of {self.describe()} has shape "
                                   f"{self.shape}, not {arr.shape}")
        if arr.dtype.kind not in "iu":
            raise ObservationError(f"an observation of {self.describe()} holds integers, "
                                   f"not {arr.dtype}")
        flat = arr.ravel()
        if flat.dtype.kind == "u" and flat.dtype.itemsize == 8:
            flat = flat.astype(object)  # past int64: compare as Python ints
        else:
            flat = flat.astype(np.int64)
        outside = (flat < self._lows) | (flat > self._highs)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            where = np.unravel_index(i, self.shape) if len(self.shape) > 1 else i
            raise ObservationError(f"element {where} of the observation is {flat[i]}, outside "
                                   f"{self.low[i]}..{self.high[i]} of {self.describe()}")
        # the id fits in an int64 (size ≤ MAX_IDS), and so does every partial sum
        return int(np.dot(flat.astype(np.int64) - self._lows, self._weights))

    def decode(self, state: int) -> np.ndarray[Any, Any]:
        digits = _unravel(self._check_id(state), self._radices)
        values = [d + lo for d, lo in zip(digits, self.low, strict=True)]
        return np.asarray(values, dtype=self.dtype).reshape(self.shape)

    def to_json(self, obs: Any) -> list[Any]:
        out: list[Any] = np.asarray(obs).tolist()
        return out

    def describe(self) -> str:
        if len(self.low) <= 4:
            bounds = f"{list(self.low)}..{list(self.high)}"
        else:
            bounds = f"{min(self.low)}..{max(self.high)}"
        return f"{self.space}({self.dtype}, {self.shape}, {bounds})"


@dataclass(frozen=True)
class TupleCodec(Codec):
    """A ``Tuple`` of encodable spaces: the mixed-radix id of its parts' ids."""

    parts: tuple[Codec, ...]

    def __post_init__(self) -> None:
        if not self.parts:
            raise UnsupportedSpace("Tuple() has no elements")
        object.__setattr__(self, "_radices", tuple(p.size for p in self.parts))
        object.__setattr__(self, "_size", _radix_size(self._radices, self.describe()))

    _radices: tuple[int, ...] = field(init=False, repr=False, compare=False, default=())
    _size: int = field(init=False, repr=False, compare=False, default=0)

    @property
    def size(self) -> int:
        return self._size

    def encode(self, obs: Any) -> int:
        if not isinstance(obs, tuple | list) or len(obs) != len(self.parts):
            raise ObservationError(f"an observation of {self.describe()} is a tuple of "
                                   f"{len(self.parts)}, not {obs!r}")
        return _ravel([p.encode(o) for p, o in zip(self.parts, obs, strict=True)], self._radices)

    def decode(self, state: int) -> tuple[Any, ...]:
        digits = _unravel(self._check_id(state), self._radices)
        return tuple(p.decode(d) for p, d in zip(self.parts, digits, strict=True))

    def to_json(self, obs: Any) -> list[Any]:
        return [p.to_json(o) for p, o in zip(self.parts, obs, strict=True)]

    def describe(self) -> str:
        return f"Tuple({', '.join(p.describe() for p in self.parts)})"


def _space_name(space: Any) -> str:
    try:
        return repr(space)
    except Exception:  # a broken __repr__ must not hide the real error
        return type(space).__name__


def codec_for_space(space: Any) -> Codec:
    """The codec of a Gymnasium observation space, or :class:`UnsupportedSpace` naming it."""
    kind = type(space).__name__
    if kind == "Discrete":
        return DiscreteCodec(int(space.n), int(space.start))
    if kind == "MultiDiscrete":
        nvec = np.asarray(space.nvec, dtype=np.int64)
        start = np.asarray(getattr(space, "start", np.zeros_like(nvec)), dtype=np.int64)
        start = np.broadcast_to(start, nvec.shape)
        return ArrayCodec("MultiDiscrete", tuple(start.ravel().tolist()),
                          tuple((start + nvec - 1).ravel().tolist()), tuple(nvec.shape),
                          str(np.dtype(space.dtype)))
    if kind == "MultiBinary":
        shape = tuple(int(n) for n in np.atleast_1d(np.asarray(space.n)).tolist())
        count = int(np.prod(shape))
        return ArrayCodec("MultiBinary", (0,) * count, (1,) * count, shape,
                          str(np.dtype(space.dtype)))
    if kind == "Tuple":
        return TupleCodec(tuple(codec_for_space(s) for s in space.spaces))
    if kind == "Box":
        dtype = np.dtype(space.dtype)
        if dtype.kind not in "iu":
            raise UnsupportedSpace(
                f"{_space_name(space)} is continuous ({dtype}): qstore's states are discrete; "
                "only a Box of an integer dtype with finite bounds has a codec")
        # gymnasium stores an infinite bound of an integer Box as the dtype's extreme.
        if not space.is_bounded("both"):
            raise UnsupportedSpace(f"{_space_name(space)} is unbounded: an integer Box needs "
                                   "finite bounds to have a codec")
        return ArrayCodec("Box", tuple(int(v) for v in np.asarray(space.low).ravel().tolist()),
                          tuple(int(v) for v in np.asarray(space.high).ravel().tolist()),
                          tuple(space.shape),
                          str(dtype))
    raise UnsupportedSpace(
        f"{_space_name(space)} has no codec: qstore encodes Discrete, MultiDiscrete, Tuple of "
        "those and integer Box spaces with finite bounds")
