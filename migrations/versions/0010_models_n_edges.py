"""models.n_edges: a sealed model's edge count, stored at its seal

``GET /models`` counted every listed model's edges per request (0.4 s a page at 2·10⁶ edges).
A sealed model takes no more edges, so its count is kept once, at the seal; a training model's
stays NULL and is counted live. Models sealed before this revision are counted here.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-23
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("models", sa.Column("n_edges", sa.BigInteger(), nullable=True))
    op.execute("UPDATE models SET n_edges = (SELECT count(*) FROM edges"
               " WHERE edges.model_id = models.id) WHERE status = 'ready'")


def downgrade() -> None:
    with op.batch_alter_table("models") as batch:
        batch.drop_column("n_edges")
