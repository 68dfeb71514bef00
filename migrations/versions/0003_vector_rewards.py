"""vector-reward models (models.components, edges.rewards); q optional

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("models", sa.Column("components", sa.JSON))
    # SQLite cannot drop a NOT NULL in place: batch mode copies the table, which must stay
    # WITHOUT ROWID (edges are clustered on their key). PostgreSQL alters it in place.
    with op.batch_alter_table("edges", table_kwargs={"sqlite_with_rowid": False}) as batch:
        batch.alter_column("q", existing_type=sa.Float, nullable=True)
        batch.add_column(sa.Column("rewards", sa.LargeBinary))


def downgrade() -> None:
    bind = op.get_bind()
    # A vector model's edges have no scalar form, and a q-less edge none in the old schema.
    bind.execute(sa.text("DELETE FROM edges WHERE rewards IS NOT NULL OR q IS NULL"))
    with op.batch_alter_table("edges", table_kwargs={"sqlite_with_rowid": False}) as batch:
        batch.drop_column("rewards")
        batch.alter_column("q", existing_type=sa.Float, nullable=False)
    op.drop_column("models", "components")
