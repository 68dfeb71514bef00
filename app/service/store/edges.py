"""The edge aggregate's SQL: writing edges, loading a model's edges for a compose, paging
them, and the bounded walk from a state. Rows go through the driver's own cursor where a Row
object per edge would cost more than the database's work; every value a user sends reaches
the database as a bound parameter, never as SQL text."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.core.graph import FloatArray, ModelEdges, TermMeta
from app.service.store import vectors
from app.service.store.db import IN_CHUNK, driver_rows, placeholder
from app.service.store.tables import Edge

EDGE_COLUMNS = ("src", "action", "dst", "q", "reward", "visits")


ON_CONFLICT = (
    " ON CONFLICT (model_id, src, action, dst) DO UPDATE"
    " SET q = excluded.q, reward = excluded.reward, rewards = excluded.rewards,"
    " visits = excluded.visits"
)
"""How a written edge meets a stored one of the same ``(src, action, dst)``: every write of
edges (the staged merge, the row upsert, the benchmarks' baselines) ends with it. What a
deterministic env's contradiction or a stochastic env's lower count refuses, the staged merge
adds to it (:func:`app.service.store.staging.merge_staged`)."""


def upsert_statement(p: str) -> str:
    """``INSERT … ON CONFLICT`` of rows ``(model_id, src, action, dst, q, reward, visits)``
    with the driver's placeholder ``p`` (``?`` or ``%s``)."""
    return ("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
            f" VALUES ({', '.join([p] * 7)})" + ON_CONFLICT)


def upsert_edges(session: Session, rows: Sequence[tuple[Any, ...]]) -> int:
    """Insert or update edges ``(model_id, src, action, dst, q, reward, visits)``.

    Returns how many rows were written. It checks nothing: a second ``dst`` of a stored
    ``(src, action)`` is a second successor (the staged write refuses it on a deterministic
    env). Runs on the driver's cursor: per-row parameter objects would cost more than the
    database's own work.
    """
    if not rows:
        return 0
    cursor = session.connection().connection.cursor()
    try:
        cursor.executemany(upsert_statement(placeholder(session)), rows)
        return int(cursor.rowcount)
    finally:
        cursor.close()


def count_edges(session: Session, model_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(Edge.model_id, func.count())
        .where(Edge.model_id.in_(model_ids))
        .group_by(Edge.model_id)
    ).all()
    counts = {int(m): int(n) for m, n in rows}
    return {m: counts.get(m, 0) for m in model_ids}


_EDGE_SELECT = "SELECT e.src, e.action, e.dst, {q}, e.visits, {reward} FROM edges e"
_NULL_AS_INF = {"sqlite": "IFNULL({}, 1e999)", "postgresql": "COALESCE({}, 'Infinity')"}
"""A NULL q or reward comes back as +inf (a stored one is always finite) so that rows stay
numeric and convert to numpy without a Python loop; it becomes NaN on arrival."""

_WHOLE_MODEL = _EDGE_SELECT + " WHERE e.model_id = {p} ORDER BY e.src, e.action, e.dst"
_REACHABLE = (
    "WITH RECURSIVE reach(state) AS ("
    " SELECT CAST({p} AS BIGINT)"
    " UNION"
    " SELECT e.dst FROM edges e JOIN reach r ON e.src = r.state WHERE e.model_id = {p}"
    ") " + _EDGE_SELECT + " JOIN reach r ON e.src = r.state"
    " WHERE e.model_id = {p} ORDER BY e.src, e.action, e.dst"
)
_FETCH_ROWS = 65_536
_INT_COLUMNS = [0, 1, 2, 4]
"""src, action, dst, visits of an edge row; q and reward are :data:`_REAL_COLUMNS`."""
_REAL_COLUMNS = [3, 5]
_EXACT_FLOAT = 2.0**53
"""Integers below it convert through a float64 exactly (one C-level pass for the rows)."""


@contextmanager
def row_pieces(session: Session, sql: str, params: tuple[Any, ...]) -> Iterator[Iterator[Any]]:
    """The rows of a query in lists of at most :data:`_FETCH_ROWS`, on the driver's own cursor
    (:func:`~app.service.store.db.driver_rows`: on psycopg streamed in chunks; a server-side
    cursor's
    ``FETCH`` would leave the server idle while each piece is converted: at 2.5·10⁶ rows
    1.7–1.9 s streamed against 2.7–2.9 s by a plain execute and 3.1–3.4 s by ``FETCH``)."""
    cursor = session.connection().connection.cursor()
    with driver_rows(cursor, sql, params, _FETCH_ROWS) as pieces:
        yield pieces


class _Columns:
    """A load's int64 columns (src, action, dst, visits) and ``reals`` float64 ones, filled in
    place a piece at a time, doubling when full. Counting the rows first would cost a scan
    (0.27 s at 2.5·10⁶ rows on PostgreSQL, 0.1–0.28 s on SQLite); a doubled array's tail is
    never written, so its pages are never faulted in (the kernel maps them on first write)."""

    def __init__(self, capacity: int, reals: int) -> None:
        self.ints = np.empty((4, capacity), dtype=np.int64)
        self.reals = np.empty((reals, capacity), dtype=np.float64)
        self.n = 0

    def add(self, ints: np.ndarray[Any, Any], reals: np.ndarray[Any, Any]) -> None:
        m = ints.shape[1]
        if self.n + m > self.ints.shape[1]:
            size = max(2 * self.ints.shape[1], self.n + m)
            for name in ("ints", "reals"):
                old = getattr(self, name)
                grown = np.empty((old.shape[0], size), dtype=old.dtype)
                grown[:, :self.n] = old[:, :self.n]
                setattr(self, name, grown)
        self.ints[:, self.n:self.n + m] = ints
        self.reals[:, self.n:self.n + m] = reals
        self.n += m

    def filled(self) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
        """The columns of the rows added: views, each row of them contiguous."""
        return self.ints[:, :self.n], self.reals[:, :self.n]


def _nan_where_inf(values: np.ndarray[Any, np.dtype[np.float64]]) -> FloatArray:
    out = np.ascontiguousarray(values)
    out[np.isposinf(out)] = np.nan
    return out


def load_edges(
    session: Session, model_id: int, gamma: float, start: int | None = None,
    meta: TermMeta | None = None, components: Sequence[str] = (), stochastic: bool = False,
) -> ModelEdges:
    """One model's edges sorted by ``(src, action, dst)``; with ``start``, only those it
    reaches, by one recursive query (over every successor). ``components``: a vector-reward
    model's reward names (its rewards load as ``[k, E]``); ``stochastic``: its env's dynamics
    (:attr:`ModelEdges.stochastic`).

    Rows are read through the driver's own cursor a piece of :data:`_FETCH_ROWS` at a time
    (:func:`row_pieces`; on PostgreSQL streamed: a plain execute held the whole result in
    libpq's memory, ~4× the arrays) into columns filled in place (:class:`_Columns`), so that a
    load's peak is its arrays and one piece; a Row
    object per edge would cost more than the database's own work. A vector model's packed
    rewards are joined per piece and decoded by one ``frombuffer``.
    """
    dialect = session.get_bind().dialect.name
    p = placeholder(session)
    null = _NULL_AS_INF.get(dialect, _NULL_AS_INF["postgresql"])
    k = len(components)
    columns = {"q": null.format("e.q"),
               "reward": "e.rewards" if k else null.format("e.reward")}
    params: tuple[int, ...]
    if start is None:
        sql, params = _WHOLE_MODEL.format(p=p, **columns), (model_id,)
    else:
        sql, params = _REACHABLE.format(p=p, **columns), (start, model_id, model_id)
    out = _Columns(_FETCH_ROWS, 1 if k else 2)
    blobs: list[bytes] = []
    with row_pieces(session, sql, params) as pieces:
        for rows in pieces:
            if k:
                cols = list(zip(*rows, strict=True))
                out.add(np.array((*cols[:3], cols[4]), dtype=np.int64),
                        np.array(cols[3:4], dtype=np.float64))
                blobs.extend(cols[5])
                continue
            flat = np.fromiter(chain.from_iterable(rows), dtype=np.float64, count=6 * len(rows))
            chunk = flat.reshape(-1, 6).T
            if np.abs(chunk[_INT_COLUMNS]).max() < _EXACT_FLOAT:
                out.add(chunk[_INT_COLUMNS], chunk[_REAL_COLUMNS])
            else:  # ids past 2⁵³ (they go up to 2⁶³−1): exact, from the driver's own ints
                src, action, dst, _, visits, _ = zip(*rows, strict=True)
                out.add(np.array((src, action, dst, visits), dtype=np.int64),
                        chunk[_REAL_COLUMNS])
    as_int, table = out.filled()
    reward = vectors.unpack(blobs, k).T.copy() if k else _nan_where_inf(table[1])
    return ModelEdges(
        src=as_int[0], action=as_int[1], dst=as_int[2],
        q=_nan_where_inf(table[0]), reward=reward, visits=as_int[3], gamma=gamma,
        meta=meta or TermMeta(model_id=model_id, gamma=gamma), components=tuple(components),
        stochastic=stochastic,
    )


Reward = float | list[float] | None
"""A stored edge's reward as the API shows it: a vector model's k rewards as a list."""
EdgeRow = tuple[int, int, int, float | None, Reward, int]


def _reward(scalar: float | None, packed: bytes | None) -> Reward:
    return vectors.decode(packed) if packed is not None else scalar


def page_query(p: str, model_id: int, vector: bool, *, src: int | None = None,
               dst: int | None = None, after: tuple[int, int, int] | None = None,
               limit: int = 1000) -> tuple[str, tuple[int, ...]]:
    """The SQL of :func:`page_edges` with the driver's placeholder ``p``, and its parameters:
    the key's order, past ``after`` on the key itself (a row value), so that a page is one
    range of the key, never a sort."""
    where, params = ["e.model_id = {p}"], [model_id]
    for column, value in (("src", src), ("dst", dst)):
        if value is not None:
            where.append(f"e.{column} = {{p}}")
            params.append(value)
    if after is not None:
        where.append("(e.src, e.action, e.dst) > ({p}, {p}, {p})")
        params.extend(after)
    reward = "e.rewards" if vector else "e.reward"
    sql = (f"SELECT e.src, e.action, e.dst, e.q, {reward}, e.visits FROM edges e"
           f" WHERE {' AND '.join(where)} ORDER BY e.src, e.action, e.dst LIMIT {{p}}")
    return sql.format(p=p), (*params, limit)


def page_edges(
    session: Session, model_id: int, vector: bool, *, src: int | None = None,
    dst: int | None = None, after: tuple[int, int, int] | None = None, limit: int = 1000,
) -> Sequence[EdgeRow]:
    """A model's edges ``(src, action, dst, q, reward, visits)`` in ``(src, action, dst)``
    order (the key's: a stochastic env's ``(src, action)`` has a row per successor), past
    ``after``, at most ``limit``; ``vector``: the model has reward components (its rewards
    come as lists).

    On the driver's own cursor, as the driver's tuples, which the page is rendered from
    (:func:`app.service.api.render.edge_page`): a Row object and a model object per edge
    made a 10 000-edge page cost a median 250–300 ms of the GIL against ~45 ms this way (both
    databases, this project's 2-core host at a load average of ~10; issue 18)."""
    sql, params = page_query(placeholder(session), model_id, vector, src=src, dst=dst,
                             after=after, limit=limit)
    cursor = session.connection().connection.cursor()
    try:
        cursor.execute(sql, params)
        rows: Sequence[Any] = cursor.fetchall()
    finally:
        cursor.close()
    if vector:
        return [(s, a, d, q, vectors.decode(r), v) for s, a, d, q, r, v in rows]
    return rows


class TooManyEdges(Exception):
    def __init__(self, edges: int, depth: int) -> None:
        super().__init__(f"more than {edges} edges within {depth} steps")
        self.edges = edges
        self.depth = depth


@dataclass(frozen=True)
class Reach:
    """What ``start`` reaches within ``depth`` steps over some models' edges: each state's
    distance, and the edges ``(model, src, action, dst, q, reward, visits)`` out of every
    state closer than ``depth``."""

    depth_of: dict[int, int]
    edges: list[tuple[int, int, int, int, float | None, Reward, int]]


def reach(
    session: Session, model_ids: Sequence[int], start: int, depth: int, max_edges: int
) -> Reach:
    """A breadth-first frontier loop (one query per step and chunk of the frontier, on the
    ``(model_id, src, action)`` key); raises :class:`TooManyEdges` past ``max_edges``."""
    depth_of = {start: 0}
    edges: list[tuple[int, int, int, int, float | None, Reward, int]] = []
    frontier = [start]
    ids = sorted(set(model_ids))
    for step in range(depth):
        if not frontier or not ids:
            break
        following: list[int] = []
        for i in range(0, len(frontier), IN_CHUNK):
            rows = session.execute(
                select(Edge.model_id, Edge.src, Edge.action, Edge.dst, Edge.q, Edge.reward,
                       Edge.rewards, Edge.visits)
                .where(Edge.model_id.in_(ids), Edge.src.in_(frontier[i:i + IN_CHUNK]))
            ).all()
            if len(edges) + len(rows) > max_edges:
                raise TooManyEdges(max_edges, step + 1)
            for m, s, a, d, q, r, packed, v in rows:
                edges.append((int(m), int(s), int(a), int(d), None if q is None else float(q),
                              _reward(None if r is None else float(r), packed), int(v)))
                if d not in depth_of:
                    depth_of[int(d)] = step + 1
                    following.append(int(d))
        frontier = sorted(following)
    return Reach(depth_of=depth_of, edges=edges)
