"""One staged write of a model's edges: stage → lock the model → merge → bump its revision.

Both ways edges arrive — an NDJSON ingest (:mod:`app.service.store.ingest`) and a Q-table upload
(:mod:`app.service.store.qtable`) — write through this one path. Rows are staged in the connection's
temporary table first (no lock on the store while they are written); the merge is one short
write transaction that locks the model's row, checks it is still training, merges (after
deleting the model's edges, for a replacement), and bumps the revision or seals the model.
Anything raised rolls all of it back: the write is all or nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import Connection, delete
from sqlalchemy.orm import Session

from app.service.store import models as model_repo
from app.service.store import staging
from app.service.store.db import IMMEDIATE
from app.service.store.tables import Edge, Env, Model

Refusal = staging.SelfContradiction | staging.StoredContradiction | staging.CountDecrease


class Contradiction(Exception):
    """A staged row the env's dynamics refuse: on a deterministic env a ``dst`` that differs
    from another staged line's or from the stored edge's, on a stochastic env a count lower
    than the stored one."""

    def __init__(self, found: Refusal) -> None:
        super().__init__(found)
        self.found = found


class StagedWrite:
    """A write of one model's edges on one connection; :meth:`close` it always."""

    def __init__(self, conn: Connection, model_id: int) -> None:
        self.conn = conn
        self.model_id = model_id
        self.staged = 0
        self.stochastic = False
        """The model's env is stochastic (set by :meth:`open`)."""

    def _require_training(self, lock: bool = False) -> tuple[Model, Env]:
        with Session(bind=self.conn) as session:
            return model_repo.require_training(session, self.model_id, lock=lock)

    def open(self) -> tuple[Model, Env]:
        """The model (404 if there is none, 409 if sealed) and its env; the staging table
        emptied for this write."""
        with self.conn.begin():
            found = self._require_training()
            staging.open_staging(self.conn)
        self.stochastic = found[1].dynamics == "stochastic"
        return found

    def stage(self, rows: Sequence[tuple[Any, ...]], vector: bool = False) -> None:
        if rows:
            with self.conn.begin():
                staging.stage_edges(self.conn, rows, vector=vector)
            self.staged += len(rows)

    def check(self) -> staging.Staged:
        """What is staged; :class:`Contradiction` if two lines give one ``(src, action)`` two
        ``dst`` on a deterministic env (on a stochastic one they are two outcomes)."""
        with self.conn.begin():
            staged = staging.staged_summary(self.conn)
            clash = staging.staged_self_contradiction(self.conn) \
                if staged.self_contradiction and not self.stochastic else None
        if clash is not None:
            raise Contradiction(clash)
        return staged

    def merge(self, staged: staging.Staged | None = None, replace: bool = False,
              seal: bool = False) -> int:
        """Merge what is staged into the model's edges (instead of them, with ``replace``)
        and bump its revision, or seal it; returns the keys written. :class:`Contradiction`
        (nothing written) if a staged row contradicts a stored edge's ``dst`` (deterministic)
        or lowers its count (stochastic)."""
        staged = staged or self.check()
        self.conn.execution_options(**{IMMEDIATE: True})
        with self.conn.begin(), Session(bind=self.conn) as session:
            # It may have been sealed or deleted while the rows were staged. The model's row
            # stays locked until the merge commits: a seal cannot slip in between.
            model, _ = model_repo.require_training(session, self.model_id, lock=True)
            if replace:
                self.conn.execute(delete(Edge).where(Edge.model_id == self.model_id))
            written = staging.merge_staged(self.conn, self.model_id, staged.repeated,
                                           self.stochastic) if staged.keys else 0
            if written != staged.keys:
                find = staging.staged_count_decrease if self.stochastic \
                    else staging.staged_contradiction
                stored: Refusal | None = find(self.conn, self.model_id)
                if stored is None:  # pragma: no cover - the model's row lock rules it out
                    raise RuntimeError(f"merged {written} of {staged.keys} staged edges")
                raise Contradiction(stored)
            if seal:
                model_repo.seal_model(session, model)
            else:
                model_repo.bump_revision(session, self.model_id)
        return written

    def close(self) -> None:
        """Empty the staging table, so the pooled connection carries nothing to its next use."""
        if self.conn.in_transaction():
            self.conn.rollback()
        self.conn.execution_options(**{IMMEDIATE: False})
        with self.conn.begin():
            staging.open_staging(self.conn)
