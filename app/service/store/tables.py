"""The schema (DESIGN.md "The data model"); Alembic's migrations create the same tables."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    UniqueConstraint,
    func,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class Base(DeclarativeBase):
    pass


def utc_now() -> datetime:
    return datetime.now(UTC)


def created_at_column() -> Mapped[datetime]:
    """Stamped by the application's clock to the microsecond, as ``sealed_at`` is: SQLite's
    ``CURRENT_TIMESTAMP`` has whole seconds and PostgreSQL's ``now()`` is the transaction's
    start, so rows made within one second or one transaction would tie in an order by it. The
    server default stays for rows written by raw SQL."""
    return mapped_column(DateTime(timezone=True), default=utc_now, server_default=func.now())


class Env(Base):
    __tablename__ = "envs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    n_states: Mapped[int] = mapped_column(BigInteger)
    n_actions: Mapped[int] = mapped_column(Integer)
    action_names: Mapped[list[str] | None] = mapped_column(JSON)
    start: Mapped[int] = mapped_column(BigInteger)
    goals: Mapped[list[int]] = mapped_column(JSON)
    horizon: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str | None] = mapped_column(String(50))
    params: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    reward_names: Mapped[list[str] | None] = mapped_column(JSON)
    dynamics: Mapped[str] = mapped_column(String(20), default="deterministic",
                                          server_default="deterministic")
    """``deterministic`` (one ``dst`` per ``(src, action)``) or ``stochastic`` (several, each
    with its own count); a model's dynamics are its env's."""
    created_at: Mapped[datetime] = created_at_column()


class Model(Base):
    __tablename__ = "models"
    # AUTOINCREMENT: SQLite would otherwise give a deleted newest model's id to the next one,
    # and an id must name one model forever (clients, aliases and cache keys hold them).
    __table_args__ = (UniqueConstraint("env_id", "task", "version"),
                      {"sqlite_autoincrement": True})

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    env_id: Mapped[int] = mapped_column(ForeignKey("envs.id", ondelete="CASCADE"), index=True)
    task: Mapped[str] = mapped_column(String(200))
    algorithm: Mapped[str] = mapped_column(String(50))
    gamma: Mapped[float] = mapped_column(Float)
    alpha: Mapped[float | None] = mapped_column(Float)
    episodes: Mapped[int | None] = mapped_column(Integer)
    seed: Mapped[int | None] = mapped_column(BigInteger)
    version: Mapped[int] = mapped_column(Integer)
    """1, 2, … per (env, task): training a task again makes a new version."""
    status: Mapped[str] = mapped_column(String(20), default="training")
    """``training`` (accepts edges) → ``ready`` (sealed: immutable, composable)."""
    components: Mapped[list[str] | None] = mapped_column(JSON)
    """A vector-reward model's k reward names; ``None``: one (scalar) reward."""
    revision: Mapped[int] = mapped_column(BigInteger, default=0)
    """Bumped by every ingest and the seal: a cached graph keyed by it is never stale."""
    n_edges: Mapped[int | None] = mapped_column(BigInteger)
    """A sealed model's edges, counted once at its seal (it takes no more), so that listing
    models counts nothing; ``None`` while it trains (its count is live)."""
    created_at: Mapped[datetime] = created_at_column()
    sealed_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class Edge(Base):
    __tablename__ = "edges"
    __table_args__ = (
        Index("ix_edges_src_dst_model", "src", "dst", "model_id"),
        Index("ix_edges_dst_model", "dst", "model_id"),
        {"sqlite_with_rowid": False},
    )

    model_id: Mapped[int] = mapped_column(
        ForeignKey("models.id", ondelete="CASCADE"), primary_key=True
    )
    src: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    action: Mapped[int] = mapped_column(Integer, primary_key=True)
    dst: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    """Part of the key: a stochastic env's ``(src, action)`` has a row per successor seen (a
    deterministic env's one, which ingest keeps unique)."""
    q: Mapped[float | None] = mapped_column(Float)
    """``None``: not stored (a model recorded without learning, or a vector model)."""
    reward: Mapped[float | None] = mapped_column(Float)
    """A scalar model's reward (``None``: not stored, recovered from q)."""
    rewards: Mapped[bytes | None] = mapped_column(LargeBinary)
    """A vector model's k rewards, k little-endian float64 (:mod:`app.service.store.vectors`);
    ``dst`` and ``visits`` are stored once for all k."""
    visits: Mapped[int] = mapped_column(BigInteger, default=0)


class Snapshot(Base):
    """A sealed model's edges as one columnar block sorted by ``(src, action)``, written once:
    a compose reads it at memory speed instead of row by row. ``layout`` places each column
    (name, numpy dtype, byte offset, count) in the block, which is stored in chunks
    (:class:`SnapshotChunk`). It is valid only for the model's ``revision``."""

    __tablename__ = "snapshots"

    model_id: Mapped[int] = mapped_column(
        ForeignKey("models.id", ondelete="CASCADE"), primary_key=True
    )
    revision: Mapped[int] = mapped_column(BigInteger)
    n_edges: Mapped[int] = mapped_column(BigInteger)
    n_bytes: Mapped[int] = mapped_column(BigInteger)
    layout: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    created_at: Mapped[datetime] = created_at_column()


class SnapshotChunk(Base):
    """A piece of a snapshot's block, with its CRC-32: PostgreSQL's bytea and SQLite's blobs
    stop at 1 GB, and a reader holds one chunk at a time besides the block."""

    __tablename__ = "snapshot_chunks"

    model_id: Mapped[int] = mapped_column(
        ForeignKey("snapshots.model_id", ondelete="CASCADE"), primary_key=True
    )
    chunk: Mapped[int] = mapped_column(Integer, primary_key=True)
    crc32: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Alias(Base):
    """A user-set name of one version of a task (``champion``), MLflow-style: setting it again
    moves it. ``latest`` is implicit (the task's newest ready version) and never stored."""

    __tablename__ = "aliases"
    __table_args__ = (Index("ix_aliases_model_id", "model_id"),)

    env_id: Mapped[int] = mapped_column(
        ForeignKey("envs.id", ondelete="CASCADE"), primary_key=True
    )
    task: Mapped[str] = mapped_column(String(200), primary_key=True)
    alias: Mapped[str] = mapped_column(String(200), primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), server_default=func.now())
