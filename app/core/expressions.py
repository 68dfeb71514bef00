"""The expression language of non-linear rewards and utilities: a whitelist over Python's
``ast``, compiled to a vectorised numpy evaluation.

An expression is over named arrays (a compose's terms: their rewards on every edge, or their
returns on every point of a front) and is built only of numbers, the names, ``+ - * /``,
integer powers (``a ** 2``, ``a ** -1``), ``min``, ``max``, ``abs``, ``where(cond, a, b)``
and conditions made of comparisons (``< <= > >= == !=``, chained as in Python) joined by
``and``, ``or``, ``not``. Anything else — an attribute, a subscript, any other call, a string, a
keyword argument — is refused when parsed, naming what and where; nothing is ever passed to
``eval``. Parsing is checked in two steps: :func:`parse` (syntax and the whitelist, needing no
names) and :meth:`Expression.bind` (every name one of the given ones).
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.contract.compose import TERM_NAME_PATTERN

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MAX_LENGTH = 1000
"""The longest expression accepted, in characters."""
MAX_DEPTH = 100
"""The deepest nesting of operations accepted (the evaluator recurses once a level)."""

NAME_PATTERN = TERM_NAME_PATTERN
"""What a name in an expression (a term's ``name``) matches."""


class ExpressionError(ValueError):
    """An expression outside the language, or over a name it is not given."""


_ARITHMETIC: dict[type[ast.operator], Callable[[FloatArray, FloatArray], FloatArray]] = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
}
_COMPARE: dict[type[ast.cmpop], Callable[[FloatArray, FloatArray], BoolArray]] = {
    ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge,
    ast.Eq: operator.eq, ast.NotEq: operator.ne,
}
_CALLS = {"min": "at least 2", "max": "at least 2", "abs": "1", "where": "3"}


def _where(node: ast.AST) -> str:
    return f"at column {getattr(node, 'col_offset', 0) + 1}"


def _refuse(node: ast.AST, what: str) -> ExpressionError:
    return ExpressionError(f"{what} {_where(node)} is not allowed: an expression has numbers, "
                           "names, + - * /, integer powers, min, max, abs, where(cond, a, b), "
                           "comparisons, and, or, not")


def _depth(tree: ast.AST) -> int:
    """The deepest nesting of ``tree``, walked without recursion."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return deepest


def _integer_exponent(node: ast.expr) -> int | None:
    """The exponent of a power if it is an integer literal (or its negation)."""
    sign = 1
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        sign = -1 if isinstance(node.op, ast.USub) else 1
        node = node.operand
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return sign * node.value
    return None


def _check(node: ast.expr, boolean: bool, names: set[str]) -> None:
    """Refuse ``node`` unless it is in the language and of the kind its place needs (a
    condition where ``boolean``, a number elsewhere); collect the names it reads."""
    kind = "a condition" if boolean else "a number"
    if isinstance(node, ast.BoolOp | ast.Compare) or (
            isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not)):
        if not boolean:
            raise ExpressionError(f"a condition {_where(node)} stands where a number is "
                                  "needed: use where(cond, a, b)")
        if isinstance(node, ast.BoolOp):
            for value in node.values:
                _check(value, True, names)
        elif isinstance(node, ast.UnaryOp):
            _check(node.operand, True, names)
        else:
            for op in node.ops:
                if type(op) not in _COMPARE:
                    raise _refuse(node, f"the comparison {type(op).__name__}")
            for operand in (node.left, *node.comparators):
                _check(operand, False, names)
        return
    if boolean:
        raise ExpressionError(f"{kind} is needed {_where(node)} (a comparison such as a > 0)")
    if isinstance(node, ast.Constant):
        if type(node.value) not in (int, float):
            raise _refuse(node, f"the literal {node.value!r}")
        try:
            float(node.value)  # type: ignore[arg-type]  # an int or a float, checked above
        except OverflowError:
            raise ExpressionError(f"the number {_where(node)} is too large") from None
    elif isinstance(node, ast.Name):
        names.add(node.id)
    elif isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, ast.USub | ast.UAdd):
            raise _refuse(node, f"the operator {type(node.op).__name__}")
        _check(node.operand, False, names)
    elif isinstance(node, ast.BinOp):
        if isinstance(node.op, ast.Pow):
            if _integer_exponent(node.right) is None:
                raise ExpressionError(f"the power {_where(node)} needs an integer literal "
                                      "exponent (a ** 2, a ** -1)")
            _check(node.left, False, names)
            return
        if type(node.op) not in _ARITHMETIC:
            raise _refuse(node, f"the operator {type(node.op).__name__}")
        _check(node.left, False, names)
        _check(node.right, False, names)
    elif isinstance(node, ast.Call):
        func = node.func.id if isinstance(node.func, ast.Name) else None
        if func not in _CALLS:
            called = func if func is not None else ast.unparse(node.func)
            raise _refuse(node, f"the call {called}(…)")
        if node.keywords:
            raise _refuse(node, f"a keyword argument of {func}")
        n = len(node.args)
        if (func in ("min", "max") and n < 2) or (func == "abs" and n != 1) or (
                func == "where" and n != 3):
            raise ExpressionError(f"{func} {_where(node)} takes {_CALLS[func]} arguments, "
                                  f"got {n}")
        for i, arg in enumerate(node.args):
            if isinstance(arg, ast.Starred):
                raise _refuse(arg, "a starred argument")
            _check(arg, func == "where" and i == 0, names)
    else:
        raise _refuse(node, f"{_describe(node)}")


def _describe(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f"the attribute .{node.attr}"
    if isinstance(node, ast.Subscript):
        return "a subscript"
    return f"a {type(node).__name__}"


@dataclass(frozen=True)
class Expression:
    """A parsed expression: its text, its tree, and the names it reads."""

    text: str
    tree: ast.expr
    names: frozenset[str]

    def bind(self, names: Sequence[str]) -> None:
        """Refuse an expression that reads a name not among ``names``."""
        unknown = sorted(self.names - set(names))
        if unknown:
            known = ", ".join(names) if names else "none"
            raise ExpressionError(f"unknown name {unknown[0]!r}: the names are the terms' "
                                  f"({known})")

    def evaluate(self, values: Mapping[str, FloatArray]) -> FloatArray:
        """The expression on every element of the named arrays (all of one shape), in
        float64; a division by zero or an overflow gives ``inf`` or NaN where it happens (the
        caller decides which elements matter)."""
        with np.errstate(all="ignore"):
            out = _number(self.tree, values)
        shape = next(iter(values.values())).shape if values else ()
        return np.broadcast_to(np.asarray(out, dtype=np.float64), shape).copy()


def _number(node: ast.expr, values: Mapping[str, FloatArray]) -> FloatArray:
    """A number of the tree :func:`_check` accepted, on numpy arrays (one recursion a
    level)."""
    if isinstance(node, ast.Constant):
        return np.asarray(node.value, dtype=np.float64)
    if isinstance(node, ast.Name):
        return values[node.id]
    if isinstance(node, ast.UnaryOp):
        operand = _number(node.operand, values)
        return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.BinOp):
        left = _number(node.left, values)
        if isinstance(node.op, ast.Pow):
            exponent = _integer_exponent(node.right)
            assert exponent is not None
            return np.power(left, float(exponent))
        return _ARITHMETIC[type(node.op)](left, _number(node.right, values))
    assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    func = node.func.id
    if func == "where":
        return np.where(_condition(node.args[0], values), _number(node.args[1], values),
                        _number(node.args[2], values))
    args = [_number(a, values) for a in node.args]
    if func == "abs":
        return np.abs(args[0])
    fold = np.minimum if func == "min" else np.maximum
    out = args[0]
    for arg in args[1:]:
        out = fold(out, arg)
    return out


def _condition(node: ast.expr, values: Mapping[str, FloatArray]) -> BoolArray:
    """A condition of the tree :func:`_check` accepted."""
    if isinstance(node, ast.UnaryOp):
        return np.logical_not(_condition(node.operand, values))
    if isinstance(node, ast.BoolOp):
        combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
        out = _condition(node.values[0], values)
        for part in node.values[1:]:
            out = combine(out, _condition(part, values))
        return out
    assert isinstance(node, ast.Compare)
    left = _number(node.left, values)
    result: BoolArray | None = None
    for op, right_node in zip(node.ops, node.comparators, strict=True):
        right = _number(right_node, values)
        step = np.asarray(_COMPARE[type(op)](left, right), dtype=np.bool_)
        result = step if result is None else np.logical_and(result, step)
        left = right
    assert result is not None
    return result


def parse(text: str) -> Expression:
    """``text`` as an :class:`Expression`, or an :class:`ExpressionError` saying what is
    outside the language and where."""
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"the expression has {len(text)} characters, more than "
                              f"{MAX_LENGTH}")
    if not text.strip():
        raise ExpressionError("the expression is empty")
    try:
        module = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"not an expression: {exc.msg} at column {exc.offset}") from None
    except (ValueError, RecursionError, MemoryError):
        raise ExpressionError("not an expression: it cannot be parsed") from None
    if _depth(module) > MAX_DEPTH:
        raise ExpressionError(f"the expression nests deeper than {MAX_DEPTH} operations")
    names: set[str] = set()
    _check(module.body, False, names)
    return Expression(text=text, tree=module.body, names=frozenset(names))
