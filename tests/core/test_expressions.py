"""app/expressions.py: what the language accepts evaluates as Python would, element by
element; everything else is refused when parsed, naming what."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.expressions import MAX_LENGTH, ExpressionError, parse

ACCEPTED = [
    ("a + b * 2 - 3 / (b + 10)", lambda a, b: a + b * 2 - 3 / (b + 10)),
    ("-a ** 2 + b ** -1", lambda a, b: -a ** 2 + b ** -1),
    ("min(a, b, 0.5) * max(a, -b)", lambda a, b: min(a, b, 0.5) * max(a, -b)),
    ("abs(a - b) + +a", lambda a, b: abs(a - b) + a),
    ("where(a > 0, a, 2 * a)", lambda a, b: a if a > 0 else 2 * a),
    ("where(-1 <= a < b and not b == 3 or a != a, 1, 0)",
     lambda a, b: 1 if (-1 <= a < b and b != 3) else 0),
    ("where(a >= b, a * b, 1e3)", lambda a, b: a * b if a >= b else 1e3),
    ("7", lambda a, b: 7),
]


@pytest.mark.parametrize(("text", "python"), ACCEPTED, ids=[t for t, _ in ACCEPTED])
def test_accepted_expressions_evaluate_as_python_does(text, python) -> None:
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.integers(-4, 5, 40).astype(float), rng.uniform(-9, 9, 40)])
    b = np.concatenate([rng.integers(-4, 5, 40).astype(float) + 0.5, rng.uniform(-9, 9, 40)])
    expression = parse(text)
    expression.bind(["a", "b"])
    got = expression.evaluate({"a": a, "b": b})
    want = np.array([float(python(x, y)) for x, y in zip(a.tolist(), b.tolist(), strict=True)])
    assert got.shape == a.shape and got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)


def test_a_division_by_zero_is_inf_or_nan_where_it_happens() -> None:
    got = parse("a / b").evaluate({"a": np.array([1.0, 0.0, 2.0]), "b": np.array([0, 0, 4.0])})
    assert math.isinf(got[0]) and math.isnan(got[1]) and got[2] == 0.5


@pytest.mark.parametrize(("text", "words"), [
    ("__import__('os').system('true')", "the call __import__"),
    ("().__class__", "the attribute .__class__"),
    ("a.real", "the attribute .real"),
    ("a[0]", "a subscript"),
    ("eval('1')", "the call eval"),
    ("(lambda: 1)()", "the call"),
    ("[a][0]", "a subscript"),
    ("a if b else a", "IfExp"),
    ("'text'", "the literal 'text'"),
    ("True", "the literal True"),
    ("a ** b", "integer literal exponent"),
    ("a ** 0.5", "integer literal exponent"),
    ("a // b", "FloorDiv"),
    ("a % b", "Mod"),
    ("where(a is b, 1, 0)", "the comparison Is"),
    ("where(a in b, 1, 0)", "the comparison In"),
    ("~a", "Invert"),
    ("min(a)", "min at column 1 takes at least 2"),
    ("where(a, a, b)", "a condition is needed"),
    ("a > b", "where(cond, a, b)"),
    ("min(*a, b)", "starred"),
    ("max(a, b, key=a)", "keyword"),
    ("a +", "not an expression"),
    ("", "empty"),
    ("10 ** 400 * 1" + "0" * 400, "too large"),
    ("x" * (MAX_LENGTH + 1), f"more than {MAX_LENGTH}"),
    ("a" + " + a" * 150, "nests deeper"),
])
def test_everything_else_is_refused_naming_what(text, words) -> None:
    with pytest.raises(ExpressionError, match=None) as caught:
        parse(text)
    assert words in str(caught.value)


def test_names_are_bound_to_the_given_ones() -> None:
    expression = parse("min(cost, risk) + where(cost > 1, gain, 0)")
    assert expression.names == {"cost", "risk", "gain"}
    expression.bind(["gain", "risk", "cost", "unused"])
    with pytest.raises(ExpressionError, match="unknown name 'risk'"):
        expression.bind(["cost", "gain"])


def test_the_longest_accepted_expression_parses() -> None:
    text = " + ".join(["a"] * 40)
    text += " " * (MAX_LENGTH - len(text))
    assert parse(text).evaluate({"a": np.ones(3)}).tolist() == [40.0, 40.0, 40.0]
