"""envs.reward_names: an env's reward components

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# The built-in kinds' components (app/envs/kinds): envs stored before this column get theirs.
KNOWN = {
    "grid": ["path", "gold", "hazard", "step-cost"],
    "query": ["closeness", "coverage"],
}


def upgrade() -> None:
    op.add_column("envs", sa.Column("reward_names", sa.JSON, nullable=True))
    envs = sa.table("envs", sa.column("kind", sa.String), sa.column("reward_names", sa.JSON))
    for kind, names in KNOWN.items():
        op.execute(envs.update().where(envs.c.kind == kind).values(reward_names=names))


def downgrade() -> None:
    with op.batch_alter_table("envs") as batch:
        batch.drop_column("reward_names")
