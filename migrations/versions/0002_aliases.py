"""aliases; model ids never reused on SQLite

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name == "sqlite":
        # A model's id must name it forever (clients, aliases and the compose cache hold ids),
        # but SQLite hands a deleted newest row's id to the next insert unless the table is
        # AUTOINCREMENT, which takes recreating it. The recreation drops the old table: with
        # foreign keys enforced that would cascade into edges, so refuse rather than risk it.
        if bind.exec_driver_sql("PRAGMA foreign_keys").scalar():
            raise RuntimeError("migration 0002 must run with PRAGMA foreign_keys=OFF on SQLite")
        with op.batch_alter_table(
            "models", recreate="always", table_kwargs={"sqlite_autoincrement": True}
        ):
            pass
    op.create_table(
        "aliases",
        sa.Column("env_id", sa.Integer, sa.ForeignKey("envs.id", ondelete="CASCADE"),
                  primary_key=True),
        sa.Column("task", sa.String(200), primary_key=True),
        sa.Column("alias", sa.String(200), primary_key=True),
        sa.Column("model_id", sa.Integer, sa.ForeignKey("models.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), server_default=sa.func.now(),
                  nullable=False),
    )
    op.create_index("ix_aliases_model_id", "aliases", ["model_id"])


def downgrade() -> None:
    op.drop_index("ix_aliases_model_id", table_name="aliases")
    op.drop_table("aliases")
