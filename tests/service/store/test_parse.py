"""The batch parser's fast path (orjson, column checks) gives exactly what the line-by-line
path gives, on valid batches of every shape, and falls back to it on anything odd."""

from __future__ import annotations

import json
import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from app.service.store.ingest import MAX_FLOAT_INT, MAX_INT64, BadLine, Bounds, parse_lines

BOUNDS = Bounds(n_states=1000, n_actions=4)
numbers = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=-MAX_FLOAT_INT, max_value=MAX_FLOAT_INT),
)
edges = st.fixed_dictionaries(
    {"src": st.integers(0, 999), "action": st.integers(0, 3), "dst": st.integers(0, 999),
     "q": numbers},
    optional={"reward": st.one_of(st.none(), numbers), "visits": st.integers(0, MAX_INT64)},
)


def expected(objs: list[dict], line_numbers: list[int]) -> list[tuple]:
    out = []
    for n, o in zip(line_numbers, objs, strict=True):
        r = o.get("reward")
        out.append((n, o["src"], o["action"], o["dst"], float(o["q"]),
                    None if r is None else float(r), o.get("visits", 0)))
    return out


def same(got: list[tuple], want: list[tuple]) -> bool:
    return [tuple(map(type, g)) for g in got] == [tuple(map(type, w)) for w in want] and got == want


def refusal(objs: list[dict], bad_at: int, field: str, value: object, bounds: Bounds) -> dict:
    """What ``BadLine`` says of the batch ``objs`` with ``value`` at ``field`` of its line
    ``bad_at + 1`` (failing the test if the batch is accepted)."""
    objs[bad_at] = {**objs[bad_at], field: value}
    lines = [json.dumps(o).encode() for o in objs]
    try:
        parse_lines(lines, list(range(1, len(lines) + 1)), bounds)
    except BadLine as exc:
        return exc.extra
    raise AssertionError(f"accepted {field}={value!r} on line {bad_at + 1}")


@settings(max_examples=200, deadline=None)
@given(st.lists(edges, min_size=1, max_size=40), st.integers(1, 10_000))
def test_fast_path_equals_the_line_by_line_reading(objs, first):
    lines = [json.dumps(o).encode() for o in objs]
    line_numbers = list(range(first, first + len(lines)))
    assert same(parse_lines(lines, line_numbers, BOUNDS), expected(objs, line_numbers))


@settings(max_examples=100, deadline=None)
@given(st.lists(edges, min_size=2, max_size=20), st.data())
def test_one_bad_value_anywhere_is_named(objs, data):
    bad_at = data.draw(st.integers(0, len(objs) - 1))
    field, value = data.draw(st.sampled_from([
        ("q", math.nan), ("q", math.inf), ("reward", -math.inf), ("src", 1000), ("dst", -1),
        ("action", 4), ("visits", -1), ("visits", MAX_INT64 + 1), ("src", True),
        ("q", "1.0"), ("dst", 2**70), ("q", 10**400),
    ]))
    refused = refusal(objs, bad_at, field, value, BOUNDS)
    assert refused["line"] == bad_at + 1
    assert refused.get("field") in (field, None)


def test_sum_overflow_of_finite_floats_is_still_accepted():
    """Finite values whose sum overflows take the line-by-line path, which accepts them."""
    objs = [{"src": 0, "action": 0, "dst": 1, "q": 1.7e308, "reward": 1.7e308}] * 3
    got = parse_lines([json.dumps(o).encode() for o in objs], [1, 2, 3], BOUNDS)
    assert [r[4] for r in got] == [1.7e308] * 3


VECTOR = Bounds(n_states=1000, n_actions=4, components=("a", "b", "c"))
vector_edges = st.fixed_dictionaries(
    {"src": st.integers(0, 999), "action": st.integers(0, 3), "dst": st.integers(0, 999),
     "reward": st.lists(numbers, min_size=3, max_size=3)},
    optional={"visits": st.integers(0, MAX_INT64), "q": st.none()},
)
scalar_edges = st.fixed_dictionaries(
    {"src": st.integers(0, 999), "action": st.integers(0, 3), "dst": st.integers(0, 999)},
    optional={"q": st.one_of(st.none(), numbers), "reward": st.one_of(st.none(), numbers),
              "visits": st.integers(0, MAX_INT64)},
).filter(lambda e: e.get("q") is not None or e.get("reward") is not None)


@settings(max_examples=200, deadline=None)
@given(st.lists(vector_edges, min_size=1, max_size=40))
def test_vector_fast_path_equals_the_line_by_line_reading(objs):
    lines = [json.dumps(o).encode() for o in objs]
    got = parse_lines(lines, list(range(1, len(lines) + 1)), VECTOR)
    want = [(n, o["src"], o["action"], o["dst"], None,
             struct.pack("<3d", *map(float, o["reward"])), o.get("visits", 0))
            for n, o in enumerate(objs, start=1)]
    assert same(got, want)
    # the line-by-line reading gives the same rows: finite rewards whose sum overflows send
    # the whole batch there
    odd = {"src": 0, "action": 0, "dst": 0, "reward": [1.7e308, 1.7e308, 0]}
    slow = parse_lines([*lines, json.dumps(odd).encode()], list(range(1, len(lines) + 2)),
                       VECTOR)
    assert same(slow[:-1], got)
    assert slow[-1][5] == struct.pack("<3d", 1.7e308, 1.7e308, 0.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(scalar_edges, min_size=1, max_size=40))
def test_q_is_optional_on_both_paths(objs):
    lines = [json.dumps(o).encode() for o in objs]
    want = [(n, o["src"], o["action"], o["dst"],
             None if o.get("q") is None else float(o["q"]),
             None if o.get("reward") is None else float(o["reward"]), o.get("visits", 0))
            for n, o in enumerate(objs, start=1)]
    assert same(parse_lines(lines, list(range(1, len(lines) + 1)), BOUNDS), want)


@settings(max_examples=100, deadline=None)
@given(st.lists(vector_edges, min_size=2, max_size=20), st.data())
def test_one_bad_reward_vector_anywhere_is_named(objs, data):
    bad_at = data.draw(st.integers(0, len(objs) - 1))
    field, value = data.draw(st.sampled_from([
        ("reward", [1.0, 2.0]), ("reward", [1.0, 2.0, 3.0, 4.0]), ("reward", 1.0),
        ("reward", None), ("reward", [1.0, math.nan, 2.0]), ("reward", [math.inf, 0, 0]),
        ("reward", [0, 0, "1"]), ("reward", [0, True, 0]), ("q", 1.0),
    ]))
    refused = refusal(objs, bad_at, field, value, VECTOR)
    assert refused["line"] == bad_at + 1
    assert refused["field"] == field
