"""envs.dynamics: an env's dynamics, deterministic (one successor per action) or stochastic

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # Every env stored before this column was deterministic (ingest refused a second dst):
    # the server default carries each one over as such.
    op.add_column("envs", sa.Column("dynamics", sa.String(20), nullable=False,
                                    server_default="deterministic"))


def downgrade() -> None:
    with op.batch_alter_table("envs") as batch:
        batch.drop_column("dynamics")
