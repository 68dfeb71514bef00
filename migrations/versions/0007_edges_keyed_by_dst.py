"""edges keyed by (model_id, src, action, dst): a stochastic env's (s, a) has several successors

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

COLUMNS = "model_id, src, action, dst, q, reward, rewards, visits"
OLD_KEY = ("model_id", "src", "action")
NEW_KEY = ("model_id", "src", "action", "dst")


def _rebuild_sqlite(key: Sequence[str]) -> None:
    """SQLite cannot change a primary key in place, and edges are clustered on theirs
    (WITHOUT ROWID): the table is copied into one with the new key, rows in key order."""
    op.create_table(
        "edges_rekeyed",
        sa.Column("model_id", sa.Integer, sa.ForeignKey("models.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("src", sa.BigInteger, nullable=False),
        sa.Column("action", sa.Integer, nullable=False),
        sa.Column("dst", sa.BigInteger, nullable=False),
        sa.Column("q", sa.Float),
        sa.Column("reward", sa.Float),
        sa.Column("rewards", sa.LargeBinary),
        sa.Column("visits", sa.BigInteger, nullable=False),
        sa.PrimaryKeyConstraint(*key),
        sqlite_with_rowid=False,
    )
    op.execute(f"INSERT INTO edges_rekeyed ({COLUMNS}) SELECT {COLUMNS} FROM edges"
               f" ORDER BY {', '.join(key)}")
    op.drop_table("edges")  # its indexes go with it
    op.rename_table("edges_rekeyed", "edges")
    op.create_index("ix_edges_src_dst_model", "edges", ["src", "dst", "model_id"])
    op.create_index("ix_edges_model_dst", "edges", ["model_id", "dst"])


def _rekey(key: Sequence[str]) -> None:
    bind = op.get_bind()
    if bind.dialect.name == "sqlite":
        _rebuild_sqlite(key)
        return
    # in place: the rows stay, the key's index is built again; the other indexes stand
    name = sa.inspect(bind).get_pk_constraint("edges")["name"] or "edges_pkey"
    op.execute(f"ALTER TABLE edges DROP CONSTRAINT {name},"
               f" ADD CONSTRAINT {name} PRIMARY KEY ({', '.join(key)})")


def upgrade() -> None:
    # Every stored edge is a deterministic one, unique by (model, src, action) already, so by
    # (model, src, action, dst) too: every row is carried over unchanged.
    _rekey(NEW_KEY)


def downgrade() -> None:
    # The old key holds one successor per (s, a): a stochastic model's (s, a) with several has
    # no form there, and goes (its other edges stay).
    op.execute(
        "DELETE FROM edges WHERE EXISTS (SELECT 1 FROM edges o WHERE o.model_id = edges.model_id"
        " AND o.src = edges.src AND o.action = edges.action AND o.dst <> edges.dst)")
    _rekey(OLD_KEY)
