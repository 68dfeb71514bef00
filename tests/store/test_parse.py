"""The batch parser's fast path (orjson, column checks) gives exactly what the line-by-line
path gives, on valid batches of every shape, and falls back to it on anything odd."""

from __future__ import annotations

import json
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from app.store.ingest import MAX_FLOAT_INT, MAX_INT64, BadLine, Bounds, parse_lines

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
    objs[bad_at] = {**objs[bad_at], field: value}
    lines = [json.dumps(o).encode() for o in objs]
    try:
        parse_lines(lines, list(range(1, len(lines) + 1)), BOUNDS)
    except BadLine as exc:
        assert exc.extra["line"] == bad_at + 1
        assert exc.extra.get("field") in (field, None)
    else:
        raise AssertionError(f"accepted {field}={value!r} on line {bad_at + 1}")


def test_sum_overflow_of_finite_floats_is_still_accepted():
    """Finite values whose sum overflows take the line-by-line path, which accepts them."""
    objs = [{"src": 0, "action": 0, "dst": 1, "q": 1.7e308, "reward": 1.7e308}] * 3
    got = parse_lines([json.dumps(o).encode() for o in objs], [1, 2, 3], BOUNDS)
    assert [r[4] for r in got] == [1.7e308] * 3
