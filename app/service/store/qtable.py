"""Dense Q-tables uploaded whole (``PUT /models/{id}/qtable``), stored as a model's edges.

A table is ``q[s][a]`` with the env's transitions ``next_state[s][a]`` (``-1``: the action is
not available there, and is skipped) and, optionally, ``reward[s][a]``. It comes as

- ``.npy``: ``q`` alone (the env must be built in, so that its transitions are known);
- ``.npz``: arrays ``q``, ``next_state`` (optional for a built-in env) and ``reward``;
- JSON: ``{"q": [[…]], "next_state": [[…]], "reward": [[…]]}``, ``null`` for an unknown reward.

Files are read with ``allow_pickle=False``, and every array's header (shape, dtype) is checked
against the env before its data is read, so neither a pickle nor a header declaring a huge
array gets further. Without rewards the edges are stored with ``reward`` NULL, and the exact
composer recovers them from the Bellman residual at the model's γ.

An upload replaces the model's edges: it is staged like an ingest (no lock on the store while
it is written) and swapped in by one short write transaction, all or nothing.
"""

from __future__ import annotations

import io
import json
import struct
import tokenize
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from itertools import chain
from typing import Any, BinaryIO

import numpy as np
import orjson
from numpy.lib import format as npy_format
from numpy.typing import NDArray
from sqlalchemy import Engine

from app.service import offload
from app.service.errors import Invalid, TooLarge
from app.service.store.staged_write import StagedWrite

ARRAYS = ("q", "next_state", "reward")
NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"
JSON_TYPES = frozenset({"application/json"})
NPY_TYPES = frozenset({"application/x-npy", "application/octet-stream", "application/x-npz",
                       "application/zip"})
MEDIA_TYPES = ("application/octet-stream", "application/x-npy", "application/x-npz",
               "application/json")
UNREADABLE: tuple[type[Exception], ...] = (
    ValueError, OSError, EOFError, zipfile.BadZipFile, SyntaxError, tokenize.TokenError,
    RuntimeError, zlib.error, struct.error, OverflowError, KeyError)
"""What reading a mangled ``.npy``/``.npz`` can raise: numpy parses the header dict with
:mod:`ast` (``SyntaxError``, ``tokenize.TokenError`` for an unclosed one), :mod:`zipfile`
refuses compression methods, encryption and versions it does not know
(``NotImplementedError`` and ``RuntimeError``, which also holds ``RecursionError``), a
corrupt deflate stream is a ``zlib.error``. Every one of them is the body's fault."""


def _why(exc: Exception) -> str:
    """A reader's error as a sentence (the tokenizer's carries a position tuple beside it)."""
    first = exc.args[0] if exc.args else None
    return str(first) if isinstance(first, str) else f"{type(exc).__name__}: {exc}"


_NUMERIC = "iuf"
_INTEGER = "iu"


class BadTable(Invalid):
    """What is wrong with an uploaded table; ``field`` names the array, ``index`` the entry."""

    def __init__(self, detail: str, field: str | None = None,
                 index: tuple[int, int] | None = None) -> None:
        extra: dict[str, Any] = {}
        if field is not None:
            extra["field"] = field
        if index is not None:
            extra["index"] = [int(index[0]), int(index[1])]
        super().__init__(detail, **extra)


@dataclass(frozen=True)
class QTable:
    q: NDArray[np.float64]
    next_state: NDArray[np.int64]
    reward: NDArray[np.float64] | None
    """NaN where a reward is not known."""

    @property
    def available(self) -> NDArray[np.bool_]:
        return self.next_state >= 0

    @property
    def n_edges(self) -> int:
        return int(self.available.sum())

    def rows(self) -> list[tuple[int, int, int, int, float, float | None, int]]:
        """Staging rows ``(line, src, action, dst, q, reward, visits)`` of the available
        entries, in ``(src, action)`` order (``line`` numbers them)."""
        src, action = np.nonzero(self.available)
        dst = self.next_state[src, action]
        q = self.q[src, action]
        if self.reward is None:
            reward: list[float | None] = [None] * len(src)
        else:
            r = self.reward[src, action]
            reward = [None if v != v else v for v in r.tolist()]  # NaN: not known
        n = len(src)
        return list(zip(range(1, n + 1), src.tolist(), action.tolist(), dst.tolist(),
                        q.tolist(), reward, [0] * n, strict=True))


# -- reading ----------------------------------------------------------------------------------


def _check_header(fp: BinaryIO, name: str, shape: tuple[int, int]) -> np.dtype[Any]:
    """Refuse an array whose header does not declare ``shape`` and a numeric dtype, before
    anything reads its data; its dtype."""
    try:
        version = npy_format.read_magic(fp)
        if version == (1, 0):
            got, _, dtype = npy_format.read_array_header_1_0(fp)
        else:
            got, _, dtype = npy_format.read_array_header_2_0(fp)
    except UNREADABLE as exc:
        raise BadTable(f"{name} is not a readable .npy array ({_why(exc)})", field=name) from exc
    if tuple(got) != shape:
        raise BadTable(f"{name} has shape {tuple(got)}; the env needs {shape} "
                       "(n_states × n_actions)", field=name)
    kinds = _INTEGER if name == "next_state" else _NUMERIC
    if dtype.kind not in kinds or dtype.hasobject:
        what = "integers" if name == "next_state" else "real numbers"
        raise BadTable(f"{name} must hold {what}; its dtype is {dtype}", field=name)
    return dtype


def _check_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo,
                  shape: tuple[int, int]) -> None:
    """A ``.npz`` member's header checked before its data is decompressed, and its declared
    size against what that header says it holds (no trailing data to inflate)."""
    name = info.filename.removesuffix(".npy")
    with archive.open(info) as fp:
        dtype = _check_header(fp, name, shape)  # type: ignore[arg-type]
        header = fp.tell()
    expected = header + shape[0] * shape[1] * dtype.itemsize
    if info.file_size != expected:
        raise BadTable(f"{name} declares {info.file_size} bytes, but a {shape} array of "
                       f"{dtype} takes {expected}", field=name)


def read_numpy(body: bytes, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
    """The arrays of a ``.npy`` (``q``) or ``.npz`` body."""
    if body.startswith(NPY_MAGIC):
        _check_header(io.BytesIO(body), "q", shape)
        return {"q": _load(body)}
    if not body.startswith(ZIP_MAGIC):
        raise BadTable("the body is neither a .npy nor a .npz file (nor JSON: send that as "
                       "application/json)")
    try:
        with zipfile.ZipFile(io.BytesIO(body)) as archive:
            members = archive.infolist()
            names = [m.filename for m in members]
            unknown = sorted(n for n in names if n.removesuffix(".npy") not in ARRAYS)
            if unknown:
                raise BadTable(f"unknown array {unknown[0]!r} in the .npz: it may hold "
                               f"{', '.join(ARRAYS)}", field=unknown[0].removesuffix(".npy"))
            twice = sorted({n for n in names if names.count(n) > 1})
            if twice:
                raise BadTable(f"the .npz holds {twice[0]!r} more than once",
                               field=twice[0].removesuffix(".npy"))
            for member in members:
                _check_member(archive, member, shape)
    except UNREADABLE as exc:
        raise BadTable(f"the body is not a readable .npz file ({_why(exc)})") from exc
    loaded = _load(body)
    if not isinstance(loaded, Mapping):  # pragma: no cover - a zip is always an NpzFile
        raise BadTable("the body is not a .npz file")
    return {name.removesuffix(".npy"): np.asarray(loaded[name]) for name in loaded}


def _load(body: bytes) -> Any:
    try:
        loaded = np.load(io.BytesIO(body), allow_pickle=False)
        if isinstance(loaded, np.lib.npyio.NpzFile):
            return {name: loaded[name] for name in loaded.files}
        return loaded
    except UNREADABLE as exc:
        raise BadTable(f"the body is not a readable .npy/.npz file ({_why(exc)})") from exc


_JSON_NUMBERS = frozenset({int, float})
_JSON_OPTIONAL_NUMBERS = frozenset({int, float, type(None)})
_JSON_INTEGERS = frozenset({int})


def _json_matrix(value: object, name: str, shape: tuple[int, int]) -> NDArray[Any]:
    if not isinstance(value, list) or not all(isinstance(row, list) for row in value):
        raise BadTable(f"{name} must be an array of arrays, indexed [s][a]", field=name)
    lengths = {len(row) for row in value}
    if len(value) != shape[0] or (lengths and lengths != {shape[1]}):
        got = (len(value), *sorted(lengths)) if len(lengths) > 1 else (len(value), *lengths)
        raise BadTable(f"{name} has shape {got}; the env needs {shape} (n_states × n_actions)",
                       field=name)
    allowed = {"q": _JSON_NUMBERS, "reward": _JSON_OPTIONAL_NUMBERS}.get(name, _JSON_INTEGERS)
    if not set(map(type, chain.from_iterable(value))) <= allowed:
        s, a = next((s, a) for s, row in enumerate(value) for a, v in enumerate(row)
                    if type(v) not in allowed)
        what = {"q": "a number", "reward": "a number or null"}.get(name, "an integer")
        raise BadTable(f"{name}[{s}][{a}] must be {what}, got {orjson.dumps(value[s][a])!r}",
                       field=name, index=(s, a))
    try:
        if name == "next_state":
            return np.array(value, dtype=np.int64).reshape(shape)
        return np.array([[np.nan if v is None else v for v in row] for row in value]
                        if name == "reward" else value, dtype=np.float64).reshape(shape)
    except OverflowError as exc:
        if name == "next_state":
            s, a = next((s, a) for s, row in enumerate(value) for a, v in enumerate(row)
                        if not -1 <= v < shape[0])
            raise BadTable(f"next_state[{s}][{a}] = {value[s][a]} is out of the env's range "
                           f"-1..{shape[0] - 1} (-1: not available)", field=name,
                           index=(s, a)) from exc
        raise BadTable(f"{name} holds a number out of range ({exc})", field=name) from exc


def _stdlib_json(body: bytes) -> Any:
    try:
        return json.loads(body)
    except (ValueError, RecursionError) as exc:
        raise BadTable(f"the body is not valid JSON ({exc})") from exc


def _json_arrays(doc: Any, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
    if not isinstance(doc, dict):
        raise BadTable('expected a JSON object {"q": [[…]], "next_state": [[…]], '
                       '"reward": [[…]]?}')
    unknown = sorted(set(doc) - set(ARRAYS))
    if unknown:
        raise BadTable(f"unknown field {unknown[0]!r}", field=unknown[0])
    return {name: _json_matrix(value, name, shape) for name, value in doc.items()
            if not (name == "reward" and value is None)}


def read_json(body: bytes, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError:
        # orjson refuses some input the stdlib reads (and names real syntax errors better)
        return _json_arrays(_stdlib_json(body), shape)
    try:
        return _json_arrays(doc, shape)
    except BadTable:
        # orjson reads an integer past 64 bits as a float: the stdlib's reading, the
        # contract, names the entry as it was sent
        return _json_arrays(_stdlib_json(body), shape)


# -- checking ---------------------------------------------------------------------------------


def _first(mask: NDArray[np.bool_]) -> tuple[int, int]:
    s, a = np.argwhere(mask)[0]
    return int(s), int(a)


def check_table(
    arrays: Mapping[str, NDArray[Any]], n_states: int, n_actions: int,
    env_next_state: NDArray[np.int64] | None,
) -> QTable:
    """The table, once every entry that will be stored is known good."""
    shape = (n_states, n_actions)
    if "q" not in arrays:
        raise BadTable("the table has no q", field="q")
    for name, array in arrays.items():
        if array.shape != shape:
            raise BadTable(f"{name} has shape {array.shape}; the env needs {shape}", field=name)
    given = arrays.get("next_state")
    if given is None:
        if env_next_state is None:
            raise BadTable("the env is not built in, so the table must bring its transitions: "
                           "send next_state (in a .npz or JSON) with q", field="next_state")
        next_state = env_next_state
    else:
        next_state = given.astype(np.int64)
        bad = (given < -1) | (given >= n_states)
        if bad.any():
            s, a = _first(bad)
            raise BadTable(f"next_state[{s}][{a}] = {int(given[s, a])} is out of the env's "
                           f"range -1..{n_states - 1} (-1: not available)",
                           field="next_state", index=(s, a))
        if env_next_state is not None and not np.array_equal(next_state, env_next_state):
            s, a = _first(next_state != env_next_state)
            raise BadTable(f"next_state[{s}][{a}] = {int(next_state[s, a])} contradicts the "
                           f"built-in env, where it is {int(env_next_state[s, a])}",
                           field="next_state", index=(s, a))
    available = next_state >= 0
    q = arrays["q"].astype(np.float64)
    bad = available & ~np.isfinite(q)
    if bad.any():
        s, a = _first(bad)
        raise BadTable(f"q[{s}][{a}] must be a finite number, got {q[s, a]}", field="q",
                       index=(s, a))
    reward = arrays.get("reward")
    if reward is not None:
        reward = reward.astype(np.float64)
        bad = available & np.isinf(reward)
        if bad.any():
            s, a = _first(bad)
            raise BadTable(f"reward[{s}][{a}] must be finite (NaN or null: not known), got "
                           f"{reward[s, a]}", field="reward", index=(s, a))
    return QTable(q=q, next_state=next_state, reward=reward)


def check_dense_size(n_states: int, n_actions: int, max_entries: int) -> None:
    """Refuse a table for an env whose dense shape holds more than ``max_entries`` entries
    (each of its arrays would be that big), before anything is read or decompressed."""
    if n_states * n_actions > max_entries:
        raise TooLarge(f"a dense table for this env holds {n_states} × {n_actions} entries, "
                       f"more than this server's limit of {max_entries} (max_qtable_entries): "
                       "post the edges as NDJSON instead", limit="max_qtable_entries")


def parse_table(
    body: bytes, media: str, n_states: int, n_actions: int,
    env_next_state: NDArray[np.int64] | None, max_edges: int,
) -> QTable:
    shape = (n_states, n_actions)
    # JSON in the parser process: its parsing holds the GIL, for seconds on a large table
    arrays = offload.run(read_json, body, shape) if media in JSON_TYPES \
        else read_numpy(body, shape)
    table = check_table(arrays, n_states, n_actions, env_next_state)
    if table.n_edges > max_edges:
        raise TooLarge(f"the table has {table.n_edges} available entries, more than this "
                       f"server's limit of {max_edges} edges a request",
                       limit="max_edges_per_request")
    return table


# -- storing ----------------------------------------------------------------------------------


def store_table(engine: Engine, model_id: int, table: QTable, seal: bool = False) -> int:
    """Replace a model's edges by the table's (sealing it too with ``seal``); returns how
    many edges it now has."""
    rows = table.rows()
    with engine.connect() as conn:
        write = StagedWrite(conn, model_id)
        try:
            write.open()
            write.stage(rows)
            # a table's keys are unique and its next_state was checked: no contradiction
            written = write.merge(replace=True, seal=seal)
        finally:
            write.close()
    if written != len(rows):  # pragma: no cover - the model's edges were just deleted
        raise RuntimeError(f"stored {written} of {len(rows)} Q-table entries")
    return written
