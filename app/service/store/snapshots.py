"""Sealed models' snapshots: each model's edges written once as a columnar block, read at
memory speed by every compose (and every API process: the block lives in the database).

The block holds one column after another — ``src``, ``action``, ``dst``, ``q``, ``reward``
(a vector-reward model's k components: k columns, a ``[k, E]`` block), ``visits`` — sorted by
``(src, action, dst)`` as the edge table's key orders them, each in the smallest dtype that
gives its values back bit for bit (ids and counts in the smallest integer; q and reward, NaN
where none was stored, in small integers when every value is one, else float32 when it is
exact, else float64), at 8-byte aligned offsets that the ``layout`` records. It is stored
in chunks of :data:`CHUNK_BYTES` (PostgreSQL's bytea and SQLite's blobs stop at 1 GB), each
with its CRC-32.

A snapshot is valid for one revision of its model. A reader gets ``None`` — and the caller
rebuilds it from the edge table — when there is none, when its revision is not the model's,
or when a chunk is missing or fails its checksum: a stale or damaged snapshot is never served.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import chain
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, delete, insert, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from app.core.graph import ModelEdges, TermMeta
from app.service.store import edges as edge_repo
from app.service.store import models as model_repo
from app.service.store.db import IMMEDIATE, driver_rows, placeholder
from app.service.store.tables import Model, Snapshot

log = logging.getLogger(__name__)

CHUNK_BYTES = 2**20
"""Small enough that fetching one chunk, which the drivers do holding the GIL (SQLite reads a
blob's pages when it is fetched, not in the step), leaves other threads a turn every few ms."""
INT_COLUMNS = ("src", "action", "dst", "visits")
COLUMNS = ("src", "action", "dst", "q", "reward", "visits")
_INT_DTYPES = (np.int8, np.int16, np.int32, np.int64)


def _smallest_int(values: np.ndarray[Any, Any]) -> np.dtype[Any]:
    lo, hi = (int(values.min()), int(values.max())) if len(values) else (0, 0)
    for dtype in _INT_DTYPES:
        info = np.iinfo(dtype)
        if info.min <= lo and hi <= info.max:
            return np.dtype(dtype)
    raise AssertionError("unreachable: the store's columns are 64-bit")


def _smallest_real(values: np.ndarray[Any, Any]) -> np.dtype[Any]:
    """Of int8, int16, int32, float32 and float64, the first that holds every value bit for
    bit (a NaN as a NaN, −0.0 with its sign): a reward of −1, 0 or 10 costs a byte, not 8."""
    v = np.asarray(values, dtype=np.float64)
    if not v.size:
        return np.dtype(np.int8)
    whole = not np.isnan(v).any() and bool(np.array_equal(v, np.trunc(v)))
    if whole and not np.signbit(v[v == 0]).any():
        lo, hi = float(v.min()), float(v.max())
        for dtype in _INT_DTYPES[:3]:
            info = np.iinfo(dtype)
            if info.min <= lo and hi <= info.max:
                return np.dtype(dtype)
    with np.errstate(over="ignore"):
        narrow = v.astype(np.float32)
    if np.array_equal(narrow.astype(np.float64), v, equal_nan=True):
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def encode(edges: ModelEdges) -> tuple[list[dict[str, Any]], np.ndarray[Any, np.dtype[np.uint8]]]:
    """The block of a model's edges (sorted by ``(src, action, dst)``) and its layout. Each
    column is narrowed straight into its place in the block: the edges and the block are all
    that is held, not a narrowed copy of every column besides."""
    layout = []
    offset = 0
    parts = []
    for name in COLUMNS:
        column = np.asarray(getattr(edges, name))
        dtype = _smallest_int(column) if name in INT_COLUMNS else _smallest_real(column)
        # a reward of k components is k columns one after the other: rows of a [k, E] block
        layout.append({"name": name, "dtype": dtype.str, "offset": offset,
                       "count": int(column.size), "shape": list(column.shape)})
        parts.append((offset, column, dtype))
        offset += -(-column.size * dtype.itemsize // 8) * 8
    block = np.zeros(offset, dtype=np.uint8)
    for start, column, dtype in parts:
        place = block[start:start + column.size * dtype.itemsize].view(dtype)
        place.reshape(column.shape)[...] = column
    return layout, block


def decode(layout: list[dict[str, Any]], block: np.ndarray[Any, np.dtype[np.uint8]],
           gamma: float, meta: TermMeta, components: tuple[str, ...] = (),
           stochastic: bool = False) -> ModelEdges | None:
    """The edges a block holds (views into it, no copy); ``None`` if the layout does not fit
    the block or the model (a ``[k, E]`` reward for its k ``components``, else one column)."""
    columns: dict[str, np.ndarray[Any, Any]] = {}
    try:
        for entry in layout:
            dtype = np.dtype(entry["dtype"])
            offset, count = int(entry["offset"]), int(entry["count"])
            if offset < 0 or offset + count * dtype.itemsize > len(block):
                return None
            columns[str(entry["name"])] = np.frombuffer(
                block, dtype=dtype, count=count, offset=offset).reshape(entry["shape"])
    except (KeyError, TypeError, ValueError):
        return None
    if set(columns) != set(COLUMNS) or len({c.shape[-1] for c in columns.values()}) != 1:
        return None
    want = (len(components), len(columns["src"])) if components else (len(columns["src"]),)
    if columns["reward"].shape != want or any(
            columns[c].ndim != 1 for c in COLUMNS if c != "reward"):
        return None
    return ModelEdges(src=columns["src"], action=columns["action"], dst=columns["dst"],
                      q=columns["q"], reward=columns["reward"], visits=columns["visits"],
                      gamma=gamma, meta=meta, components=components, stochastic=stochastic)


def driver_cursor(conn: Connection) -> Any:
    """The driver's cursor; on psycopg in binary mode, so that bytea travels as bytes rather
    than as twice as many hex digits."""
    if conn.dialect.name == "postgresql" and conn.dialect.driver == "psycopg":
        return conn.connection.driver_connection.cursor(binary=True)  # type: ignore[union-attr]
    return conn.connection.cursor()


@contextmanager
def chunk_rows(conn: Connection, model_id: int, columns: str = "chunk, crc32, data"
               ) -> Iterator[Iterator[Any]]:
    """The rows of a model's chunks in order, ``columns`` of each, one row at a time: psycopg
    streams them (libpq's single-row mode), where a plain execute would hold the whole result
    in libpq's memory beside the block being filled (twice the memory, and slower: at 190 MB a
    model, 0.58 s against 0.34 s to fetch two); SQLite's cursor steps row by row anyway."""
    sql = (f"SELECT {columns} FROM snapshot_chunks WHERE model_id = {placeholder(conn)}"
           " ORDER BY chunk")
    with driver_rows(driver_cursor(conn), sql, (model_id,)) as pieces:
        yield chain.from_iterable(pieces)


def read(session: Session, model: model_repo.ModelRef) -> ModelEdges | None:
    """The model's snapshot for its current revision, checked chunk by chunk; ``None`` if it
    has none for that revision or it is damaged."""
    header = session.execute(
        select(Snapshot.revision, Snapshot.n_bytes, Snapshot.layout)
        .where(Snapshot.model_id == model.id)
    ).one_or_none()
    if header is None or header.revision != model.revision:
        return None
    block = np.empty(int(header.n_bytes), dtype=np.uint8)
    filled = 0
    # a chunk at a time: the block and one chunk are all that is held
    with chunk_rows(session.connection(), model.id) as rows:
        for expected, row in enumerate(rows):
            chunk, crc, data = int(row[0]), int(row[1]), row[2]
            if chunk != expected or filled + len(data) > len(block) or zlib.crc32(data) != crc:
                return None
            block[filled:filled + len(data)] = np.frombuffer(data, dtype=np.uint8)
            filled += len(data)
    if filled != len(block):
        return None
    return decode(header.layout, block, model.gamma, model.meta, model.components or (),
                  model.stochastic)


def write(conn: Connection, model_id: int, revision: int, edges: ModelEdges) -> None:
    """Replace the model's snapshot by one of ``edges`` for ``revision`` (the caller owns the
    transaction)."""
    layout, block = encode(edges)
    conn.execute(delete(Snapshot).where(Snapshot.model_id == model_id))  # its chunks cascade
    conn.execute(insert(Snapshot).values(model_id=model_id, revision=revision,
                                         n_edges=len(edges), n_bytes=len(block), layout=layout))
    p = placeholder(conn)
    cursor = driver_cursor(conn)
    try:
        for chunk, start in enumerate(range(0, len(block), CHUNK_BYTES)):
            data = block[start:start + CHUNK_BYTES].tobytes()
            cursor.execute(
                f"INSERT INTO snapshot_chunks (model_id, chunk, crc32, data)"
                f" VALUES ({p}, {p}, {p}, {p})",
                (model_id, chunk, zlib.crc32(data), data),
            )
    finally:
        cursor.close()


def store(engine: Engine, model_id: int) -> bool:
    """Write the snapshot of a sealed model from its edge table (at its seal). Returns whether
    it was written; a failure leaves the snapshot to the next compose."""
    with Session(engine) as session:
        ref = model_repo.get_model_refs(session, [model_id]).get(model_id)
        if ref is None or ref.status != "ready":
            return False
        edges = edge_repo.load_edges(session, model_id, ref.gamma, components=ref.components or (),
                                     stochastic=ref.stochastic)
    return _store(engine, model_id, ref.revision, edges)


def _store(engine: Engine, model_id: int, revision: int, edges: ModelEdges) -> bool:
    """One short write transaction that holds the model's row (two writers take turns) and
    writes the snapshot only if the model is still at ``revision``, the one ``edges`` were
    read at."""
    try:
        with engine.connect() as conn:
            conn.execution_options(**{IMMEDIATE: True})
            with conn.begin():
                now = conn.execute(select(Model.revision).where(Model.id == model_id)
                                   .with_for_update(key_share=True)).scalar_one_or_none()
                if now != revision:
                    return False
                write(conn, model_id, revision, edges)
        return True
    except (SQLAlchemyError, engine.dialect.loaded_dbapi.Error):
        log.warning("could not write the snapshot of model %s; the next compose will",
                    model_id, exc_info=True)
        return False


def load(session: Session, model: model_repo.ModelRef) -> tuple[ModelEdges, bool]:
    """A sealed model's edges: from its snapshot, or else from the edge table, writing the
    snapshot for the next compose. Returns the edges and whether the snapshot served them."""
    edges = read(session, model)
    if edges is not None:
        return edges, True
    edges = edge_repo.load_edges(session, model.id, model.gamma, None, model.meta,
                                 model.components or (), model.stochastic)
    bind = session.get_bind()
    _store(bind if isinstance(bind, Engine) else bind.engine, model.id, model.revision, edges)
    return edges, False
