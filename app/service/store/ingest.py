"""Streaming NDJSON ingest: a request's edges, parsed and staged a batch at a time.

A request is all or nothing: batches are staged in the connection's temporary table and
merged into ``edges`` in one transaction only after the last line parsed and every check
passed, so a bad line anywhere or a contradicting ``dst`` leaves nothing behind. The body
arrives whole first (spooled by :mod:`app.service.api.spool`: a slow client holds no connection, and
a body that ends early or stalls never reaches the store); lines are then parsed and staged
``batch_lines`` at a time. Staging takes no lock on the store, so a large upload does not hold
up other writers; the merge is the only write.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import chain, repeat
from operator import itemgetter
from typing import IO, Any

import numpy as np
import orjson
from sqlalchemy import Engine

from app.service.errors import Invalid
from app.service.store import staging, vectors
from app.service.store.staged_write import Contradiction, StagedWrite

FIELDS = frozenset({"src", "action", "dst", "q", "reward", "visits"})
MAX_INT64 = 2**63 - 1
"""The largest ``visits`` the store's BIGINT column holds."""
MAX_FLOAT_INT = int(sys.float_info.max)
"""The largest int a float holds: q and reward are stored as floats."""
REQUIRED = ("src", "action", "dst")
MAX_LINE_BYTES = 64 * 1024
"""An edge is a short line; a longer unfinished line is refused before it is held whole."""

StagingRow = tuple[int, int, int, int, float | None, float | bytes | None, int]
"""``(line, src, action, dst, q, reward, visits)``; ``reward`` is a scalar model's reward, or a
vector model's k rewards packed into one value (:mod:`app.service.store.vectors`)."""


class BadLine(Invalid):
    """A line of the body that is not a valid edge; ``line`` is its 1-based number."""

    def __init__(self, line: int, detail: str, field: str | None = None) -> None:
        extra: dict[str, Any] = {"line": line}
        if field is not None:
            extra["field"] = field
        super().__init__(f"line {line}: {detail}", **extra)


@dataclass(frozen=True)
class Bounds:
    """What a line is checked against: the env's ranges and the model's reward shape."""

    n_states: int
    n_actions: int
    components: tuple[str, ...] = ()
    """A vector model's reward names (its lines carry ``"reward": [r1, …, rk]``); empty: one
    scalar reward."""
    stochastic: bool = False
    """The env is stochastic: each line's ``visits`` is the count n(s, a, s'), at least 1."""

    @property
    def min_visits(self) -> int:
        # a stochastic edge's count is what its probability is estimated from: an edge seen 0
        # times was never seen
        return 1 if self.stochastic else 0

    def describe(self) -> str:
        names = ", ".join(map(repr, self.components))
        return f"{len(self.components)} components ({names})"


def _is_int(v: object) -> bool:
    return type(v) is int


def _is_number(v: object) -> bool:
    """A finite float, or an int that converts to one (``math.isfinite`` overflows past it)."""
    if type(v) is float:
        return math.isfinite(v)
    return type(v) is int and -MAX_FLOAT_INT <= v <= MAX_FLOAT_INT


def _check_vector_reward(reward: object, line: int, bounds: Bounds) -> None:
    k = len(bounds.components)
    if reward is None:
        raise BadLine(line, f"missing reward: the model has {bounds.describe()}, so each edge "
                            f"carries \"reward\": [r1, …, r{k}]", "reward")
    if type(reward) is not list:
        got = "a number" if _is_number(reward) else json.dumps(reward)
        raise BadLine(line, f"reward must be a list of {k} finite numbers, one per component "
                            f"of the model's {bounds.describe()}; got {got}", "reward")
    if len(reward) != k:
        raise BadLine(line, f"reward has {len(reward)} values, but the model has "
                            f"{bounds.describe()}", "reward")
    for i, v in enumerate(reward):
        if not _is_number(v):
            raise BadLine(line, f"reward[{i}] ({bounds.components[i]!r}) must be a finite "
                                f"number, got {v!r}", "reward")


def _check_line(obj: object, line: int, bounds: Bounds) -> None:
    """Raise :class:`BadLine` naming what is wrong with one decoded line, if anything."""
    if not isinstance(obj, dict):
        raise BadLine(line, "expected a JSON object {src, action, dst, q?, reward?, visits?}")
    unknown = sorted(obj.keys() - FIELDS)
    if unknown:
        raise BadLine(line, f"unknown field {unknown[0]!r}", unknown[0])
    for name in REQUIRED:
        if name not in obj:
            raise BadLine(line, f"missing field {name!r}", name)
    for name, limit in (("src", bounds.n_states), ("dst", bounds.n_states),
                        ("action", bounds.n_actions)):
        v = obj[name]
        if not _is_int(v):
            raise BadLine(line, f"{name} must be an integer, got {json.dumps(v)}", name)
        if not 0 <= v < limit:
            raise BadLine(line, f"{name} {v} is out of the env's range 0..{limit - 1}", name)
    q = obj.get("q")
    reward = obj.get("reward")
    if bounds.components:
        if q is not None:
            raise BadLine(line, f"the model has {bounds.describe()}: its edges carry no q (one "
                                "q cannot stand for its rewards); leave q out", "q")
        _check_vector_reward(reward, line, bounds)
    else:
        if q is not None and not _is_number(q):
            raise BadLine(line, f"q must be a finite number or null, got {q!r}", "q")
        if type(reward) is list:
            raise BadLine(line, "reward is a list, but the model has one reward (no "
                                "components): send a number, or create the model with "
                                "components", "reward")
        if reward is not None and not _is_number(reward):
            raise BadLine(line, f"reward must be a finite number or null, got {reward!r}",
                          "reward")
        if q is None and reward is None:
            raise BadLine(line, "missing field 'q': an edge carries q, reward or both, and "
                                "this one has neither", "q")
    if bounds.stochastic and "visits" not in obj:
        raise BadLine(line, "missing field 'visits': on a stochastic env each edge carries its "
                            "count n(s, a, s'), an integer ≥ 1", "visits")
    visits = obj.get("visits", 0)
    if not _is_int(visits) or not bounds.min_visits <= visits <= MAX_INT64:
        what = ("the count n(s, a, s') of a stochastic env's edge (counts, not probabilities) "
                "must be" if bounds.stochastic else "visits must be")
        raise BadLine(line, f"{what} an integer in {bounds.min_visits}..{MAX_INT64}, got "
                            f"{visits!r}", "visits")


_INT_TYPES = frozenset({int})
_FLOAT_TYPES = frozenset({float})
_NUMBER_TYPES = frozenset({int, float})
_OPTIONAL_FLOAT_TYPES = frozenset({float, type(None)})
_LIST_TYPES = frozenset({list})
_src, _action, _dst = (itemgetter(name) for name in REQUIRED)


def _all_ints(values: list[Any]) -> bool:
    """Every value is an ``int`` (not a ``bool``, whose type differs)."""
    return set(map(type, values)) <= _INT_TYPES


def _all_finite_numbers(values: list[Any]) -> bool:
    """Every value is a finite float or an int within float range (``None`` excluded).

    All floats, the wire format of every worker, is one C-level sum: a NaN or an infinity
    makes it non-finite (so does an overflowing sum of finite values, a false alarm that
    sends the batch down the line-by-line path, which then accepts it).
    """
    types = set(map(type, values))
    if types <= _FLOAT_TYPES:
        return math.isfinite(sum(values))
    return types <= _NUMBER_TYPES and all(map(_is_number, values))


def _neither(q: object, reward: object) -> bool:
    return q is None and reward is None


def _as_floats(values: list[Any]) -> list[Any]:
    """q and reward are floats in the store: an int (``"q": 3``) goes in as one."""
    if set(map(type, values)) <= _OPTIONAL_FLOAT_TYPES:
        return values
    return [v if v is None else float(v) for v in values]


def _columns_ok(objs: list[Any], bounds: Bounds) -> tuple[list[Any], list[Any]] | None:
    """The batch's ``q`` and ``reward`` columns checked by C-level passes, or ``None`` if
    something is wrong somewhere (the caller then finds it line by line)."""
    n = len(objs)
    q: list[Any] = list(map(dict.get, objs, repeat("q")))
    reward: list[Any] = list(map(dict.get, objs, repeat("reward")))
    if bounds.components:
        k = len(bounds.components)
        if q.count(None) != n or set(map(type, reward)) != _LIST_TYPES \
                or set(map(len, reward)) != {k}:
            return None
        flat = list(chain.from_iterable(reward))
        if not _all_finite_numbers(flat):
            return None
        return q, vectors.pack(flat, k)  # numpy converts an int as float() does
    if not (_all_finite_numbers([v for v in q if v is not None])
            and _all_finite_numbers([r for r in reward if r is not None])):
        return None
    if None in q and None in reward and any(map(_neither, q, reward)):
        return None
    return _as_floats(q), _as_floats(reward)


def parse_lines(
    lines: Sequence[bytes], numbers: Sequence[int], bounds: Bounds
) -> list[StagingRow]:
    """Decode and validate a batch of non-blank lines into staging rows.

    The batch is decoded as one JSON array (one parser call instead of one per line) and
    checked column by column with C-level passes (this is the server's share of an ingest's
    cost); only when something is wrong does it go line by line to name the first bad line.
    """
    joined = b"[" + b",".join(lines) + b"]"
    try:
        # orjson: three times the stdlib's speed. Whatever it refuses or reads otherwise
        # (NaN, integers past 64 bits, which it reads as floats) fails a check below, and the
        # batch goes line by line through the stdlib, whose reading is the contract.
        objs = orjson.loads(joined)
        ok = type(objs) is list and len(objs) == len(lines)
    except orjson.JSONDecodeError:
        ok = False
    if ok:
        try:
            src = list(map(_src, objs))
            action = list(map(_action, objs))
            dst = list(map(_dst, objs))
            visits = list(map(dict.get, objs, repeat("visits"), repeat(0)))
            ok = (
                FIELDS.issuperset(chain.from_iterable(objs))
                and _all_ints(src) and _all_ints(action) and _all_ints(dst)
                and _all_ints(visits)
                and min(src) >= 0 and max(src) < bounds.n_states
                and min(dst) >= 0 and max(dst) < bounds.n_states
                and min(action) >= 0 and max(action) < bounds.n_actions
                and min(visits) >= bounds.min_visits and max(visits) <= MAX_INT64
                and _one_object_a_line(joined, lines)
            )
            values = _columns_ok(objs, bounds) if ok else None
        except (TypeError, KeyError, AttributeError, OverflowError):
            values = None
        if values is not None:
            q, reward = values
            return list(zip(numbers, src, action, dst, q, reward, visits, strict=True))
    k = len(bounds.components)
    edges: list[StagingRow] = []
    for raw, line in zip(lines, numbers, strict=True):
        try:
            obj = json.loads(raw)
        except (ValueError, RecursionError) as exc:  # a line nested deeper than the stack
            raise BadLine(line, f"not valid JSON ({exc.args[0] if exc.args else exc})") from exc
        _check_line(obj, line, bounds)
        q, r = obj.get("q"), obj.get("reward")
        value: float | bytes | None = vectors.pack(r, k)[0] if k else (
            None if r is None else float(r))
        edges.append((line, obj["src"], obj["action"], obj["dst"],
                      None if q is None else float(q), value, obj.get("visits", 0)))
    return edges


def _one_object_a_line(joined: bytes, lines: Sequence[bytes]) -> bool:
    """Whether the batch decoded as one array has exactly one object on each line.

    Decoding the joined lines does not see where each line ends: an object split over two
    lines next to a line holding two objects decodes to as many objects as lines. Every
    object has its own ``{`` and ``}`` outside any string, so when the batch holds exactly
    one ``{`` and one ``}`` per line, and the k-th of each lies on line k, those are all the
    braces there are and object k lies on line k: each line on its own decodes to its
    object. Otherwise (a brace inside a string too) the caller decodes line by line.
    """
    n = len(lines)
    text = np.frombuffer(joined, dtype=np.uint8)
    opens = np.flatnonzero(text == ord("{"))
    closes = np.flatnonzero(text == ord("}"))
    if len(opens) != n or len(closes) != n:
        return False
    # line k is joined[first[k]:first[k] + len(line k)], after "[" and k commas
    first = np.empty(n + 1, dtype=np.int64)
    first[0] = 1
    np.cumsum(np.fromiter(map(len, lines), dtype=np.int64, count=n) + 1, out=first[1:])
    first[1:] += 1
    lo, hi = first[:-1], first[1:] - 1
    return bool(((opens >= lo) & (closes < hi) & (opens < closes)).all()
                and (opens[1:] > closes[:-1]).all())


def _batches(
    body: IO[bytes], batch_lines: int, chunk_bytes: int = 1 << 20
) -> Iterator[tuple[list[bytes], list[int]]]:
    """Group a body into batches of non-blank lines with their 1-based numbers."""
    tail = b""
    lines: list[bytes] = []
    numbers: list[int] = []
    count = 0
    while chunk := body.read(chunk_bytes):
        parts = (tail + chunk).split(b"\n")
        tail = parts.pop()
        if len(tail) > MAX_LINE_BYTES or max(map(len, parts), default=0) > MAX_LINE_BYTES:
            # a line that never ends would be held whole, and re-copied with every chunk
            long = next((i for i, part in enumerate(parts) if len(part) > MAX_LINE_BYTES),
                        len(parts))
            raise BadLine(count + long + 1, f"longer than {MAX_LINE_BYTES} bytes: not an edge")
        for part in parts:
            count += 1
            if part.strip():
                lines.append(part)
                numbers.append(count)
        if len(lines) >= batch_lines:
            yield lines, numbers
            lines, numbers = [], []
    if tail.strip():
        lines.append(tail)
        numbers.append(count + 1)
    if lines:
        yield lines, numbers


def _as_bad_line(exc: Contradiction) -> BadLine:
    found = exc.found
    if isinstance(found, staging.SelfContradiction):
        return BadLine(found.line, f"dst {found.dst} contradicts line {found.earlier_line} "
                                   f"(src {found.src}, action {found.action}) -> "
                                   f"{found.earlier_dst}: the env is deterministic", "dst")
    if isinstance(found, staging.CountDecrease):
        return BadLine(found.line, f"visits {found.visits} is lower than the stored count "
                                   f"{found.stored_visits} of (src {found.src}, action "
                                   f"{found.action}) -> {found.dst}: counts n(s, a, s') are "
                                   "absolute and never decrease; send the total", "visits")
    return BadLine(found.line, f"dst {found.dst} contradicts the stored edge (src {found.src}, "
                               f"action {found.action}) -> {found.stored_dst}: the env is "
                               "deterministic", "dst")


def ingest(engine: Engine, model_id: int, body: IO[bytes], batch_lines: int) -> int:
    """Store one request's edges, its whole body at hand (``app.service.api.spool``), for a model in
    training; returns how many lines were accepted. Blocking: run it in a worker thread."""
    with engine.connect() as conn:
        write = StagedWrite(conn, model_id)
        try:
            model, env = write.open()
            bounds = Bounds(int(env.n_states), int(env.n_actions), tuple(model.components or ()),
                            write.stochastic)
            for lines, numbers in _batches(body, batch_lines):
                write.stage(parse_lines(lines, numbers, bounds), vector=bool(bounds.components))
            if write.staged:  # nothing sent, nothing changed: the revision (and caches) stand
                write.merge()
            return write.staged
        except Contradiction as exc:
            raise _as_bad_line(exc) from None
        finally:
            write.close()
