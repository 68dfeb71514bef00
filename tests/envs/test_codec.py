"""Observation codecs: every id round-trips, every sample encodes, bad observations and spaces
are refused by name."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.envs.codec import (
    ArrayCodec,
    DiscreteCodec,
    ObservationError,
    TupleCodec,
    UnsupportedSpace,
    codec_for_space,
)

spaces = pytest.importorskip("gymnasium.spaces")


def _round_trip(space, codec):
    """Every id decodes to an observation of the space that encodes back to it, and its JSON
    is plain; distinct ids give distinct observations."""
    seen = set()
    for state in range(codec.size):
        obs = codec.decode(state)
        assert space.contains(obs), (state, obs)
        assert codec.encode(obs) == state
        text = json.dumps(codec.to_json(obs))
        seen.add(text)
        assert codec.encode(_from_json(space, json.loads(text))) == state
    assert len(seen) == codec.size


def _from_json(space, value):
    if isinstance(space, spaces.Tuple):
        return tuple(_from_json(s, v) for s, v in zip(space.spaces, value, strict=True))
    if isinstance(space, spaces.Discrete):
        return value
    return np.asarray(value, dtype=space.dtype)


@pytest.mark.parametrize(
    ("space", "size"),
    [
        (spaces.Discrete(16), 16),
        (spaces.Discrete(5, start=-2), 5),
        (spaces.MultiDiscrete([3, 4, 2]), 24),
        (spaces.MultiDiscrete([[2, 3], [3, 2]]), 36),
        (spaces.MultiDiscrete([3, 4], start=[1, -1]), 12),
        (spaces.MultiBinary(4), 16),
        (spaces.Tuple((spaces.Discrete(3), spaces.Discrete(4, start=1), spaces.Discrete(2))), 24),
        (spaces.Tuple((spaces.Discrete(2), spaces.MultiDiscrete([2, 3]))), 12),
        (spaces.Box(0, 10, shape=(2,), dtype=np.int32), 121),
        (spaces.Box(np.array([-1, 0]), np.array([1, 4]), dtype=np.int64), 15),
        (spaces.Box(0, 2, shape=(2, 2), dtype=np.uint8), 81),
    ],
    ids=repr,
)
def test_round_trip(space, size):
    codec = codec_for_space(space)
    assert codec.size == size
    _round_trip(space, codec)
    space.seed(0)
    for _ in range(20):
        obs = space.sample()
        assert codec.encode(codec.decode(codec.encode(obs))) == codec.encode(obs)


def test_mixed_radix_order_is_row_major():
    """A ``[row, col]`` observation gets ``row · n_cols + col``: ids read like the grid."""
    codec = codec_for_space(spaces.Box(0, np.array([10, 4]), dtype=np.int32))
    assert codec.encode(np.array([2, 3], dtype=np.int32)) == 2 * 5 + 3
    assert codec.decode(13).tolist() == [2, 3]
    assert codec.decode(13).dtype == np.int32
    tup = codec_for_space(spaces.Tuple((spaces.Discrete(32), spaces.Discrete(11),
                                        spaces.Discrete(2))))
    assert tup.encode((5, 3, 1)) == (5 * 11 + 3) * 2 + 1
    assert tup.decode((5 * 11 + 3) * 2 + 1) == (5, 3, 1)


def test_decoded_observations_are_what_the_env_returns():
    assert isinstance(codec_for_space(spaces.Discrete(4)).decode(2), int)
    multi = codec_for_space(spaces.MultiDiscrete([3, 3]))
    assert multi.decode(4).dtype == spaces.MultiDiscrete([3, 3]).dtype
    assert multi.to_json(multi.decode(4)) == [1, 1]
    assert isinstance(codec_for_space(spaces.Discrete(4)).decode_json(3), int)


def test_big_spaces_use_exact_integers():
    """A product past float precision still round-trips (Python ints, not float64)."""
    codec = codec_for_space(spaces.MultiDiscrete([2**20] * 3))
    assert codec.size == 2**60
    obs = np.array([2**20 - 1, 12345, 2**19], dtype=np.int64)
    assert codec.decode(codec.encode(obs)).tolist() == obs.tolist()
    assert codec.encode(codec.decode(codec.size - 1)) == codec.size - 1


@pytest.mark.parametrize(
    ("space", "named"),
    [
        (spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32), "Box"),
        (spaces.Box(0, 1, shape=(2,), dtype=np.float64), "continuous"),
        (spaces.Dict({"a": spaces.Discrete(2)}), "Dict"),
        (spaces.Text(5), "Text"),
        (spaces.Box(-np.inf, 0, shape=(1,), dtype=np.int64), "unbounded"),
        (spaces.Box(np.iinfo(np.int64).min, 0, shape=(1,), dtype=np.int64), "too large"),
        (spaces.MultiDiscrete([2**32] * 2), "too large"),
        (spaces.Tuple((spaces.Discrete(2), spaces.Box(0.0, 1.0, shape=(1,)))), "continuous"),
    ],
    ids=lambda v: v if isinstance(v, str) else type(v).__name__,
)
def test_unsupported_spaces_are_named(space, named):
    with pytest.raises(UnsupportedSpace) as exc:
        codec_for_space(space)
    message = str(exc.value)
    assert named in message
    assert type(space).__name__ in message or "Box" in message


@pytest.mark.parametrize(
    ("codec", "obs", "says"),
    [
        (DiscreteCodec(4), 4, "outside"),
        (DiscreteCodec(4, start=1), 0, "outside"),
        (DiscreteCodec(4), 1.5, "integer"),
        (DiscreteCodec(4), True, "integer"),
        (DiscreteCodec(4), "2", "integer"),
        (ArrayCodec("Box", (0, 0), (3, 3), (2,), "int32"), [1, 4], "outside"),
        (ArrayCodec("Box", (0, 0), (3, 3), (2,), "int32"), [1, 2, 3], "shape"),
        (ArrayCodec("Box", (0, 0), (3, 3), (2,), "int32"), [1.0, 2.5], "integers"),
        (ArrayCodec("Box", (0, 0), (3, 3), (2,), "int32"), "ab", "shape"),
        (TupleCodec((DiscreteCodec(2), DiscreteCodec(3))), (1,), "tuple of 2"),
        (TupleCodec((DiscreteCodec(2), DiscreteCodec(3))), (1, 3), "outside"),
    ],
)
def test_bad_observations(codec, obs, says):
    with pytest.raises(ObservationError, match=says):
        codec.encode(obs)


@pytest.mark.parametrize("state", [-1, 16, 2.0, True])
def test_bad_ids(state):
    with pytest.raises(ObservationError):
        DiscreteCodec(16).decode(state)


def test_codecs_need_no_gymnasium():
    """The core builds and uses codecs from their parameters alone."""
    codec = ArrayCodec("MultiDiscrete", (0, 1), (2, 3), (2,), "int64")
    assert codec.size == 9
    assert codec.encode([2, 3]) == 8
    assert "MultiDiscrete" in codec.describe()
