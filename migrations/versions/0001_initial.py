"""envs, models, edges

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "envs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
        sa.Column("n_states", sa.BigInteger, nullable=False),
        sa.Column("n_actions", sa.Integer, nullable=False),
        sa.Column("action_names", sa.JSON),
        sa.Column("start", sa.BigInteger, nullable=False),
        sa.Column("goals", sa.JSON, nullable=False),
        sa.Column("horizon", sa.Integer, nullable=False),
        sa.Column("kind", sa.String(50)),
        sa.Column("params", sa.JSON),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(),
                  nullable=False),
    )
    op.create_table(
        "models",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("env_id", sa.Integer, sa.ForeignKey("envs.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("task", sa.String(200), nullable=False),
        sa.Column("algorithm", sa.String(50), nullable=False),
        sa.Column("gamma", sa.Float, nullable=False),
        sa.Column("alpha", sa.Float),
        sa.Column("episodes", sa.Integer),
        sa.Column("seed", sa.BigInteger),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("revision", sa.BigInteger, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(),
                  nullable=False),
        sa.Column("sealed_at", sa.DateTime(timezone=True)),
        sa.UniqueConstraint("env_id", "task", "version"),
    )
    op.create_index("ix_models_env_id", "models", ["env_id"])
    op.create_table(
        "edges",
        sa.Column("model_id", sa.Integer, sa.ForeignKey("models.id", ondelete="CASCADE"),
                  primary_key=True),
        sa.Column("src", sa.BigInteger, primary_key=True),
        sa.Column("action", sa.Integer, primary_key=True),
        sa.Column("dst", sa.BigInteger, nullable=False),
        sa.Column("q", sa.Float, nullable=False),
        sa.Column("reward", sa.Float),
        sa.Column("visits", sa.BigInteger, nullable=False),
        sqlite_with_rowid=False,
    )
    op.create_index("ix_edges_src_dst_model", "edges", ["src", "dst", "model_id"])
    op.create_index("ix_edges_model_dst", "edges", ["model_id", "dst"])


def downgrade() -> None:
    op.drop_table("edges")
    op.drop_table("models")
    op.drop_table("envs")
