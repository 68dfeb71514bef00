"""edges' second index by (dst, model_id) instead of (model_id, dst)

The deterministic merge probes each staged row's ``(model_id, src, action)`` for a stored
``dst`` that differs. Once ``edges`` had been analysed while it held other models' rows, a new
model's id was not in the statistics: PostgreSQL estimated it at one row, the smaller
``(model_id, dst)`` index tied the primary key, and the probe ran on it, reading every stored
row of the model per staged row (a quadratic ingest: a model's second 50 000-line request took
minutes). With ``dst`` first the index cannot serve a probe by ``model_id`` at all, and still
serves what it is for: a model's edges into one ``dst`` (``GET /models/{id}/edges?dst=``).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-16
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.drop_index("ix_edges_model_dst", table_name="edges")
    op.create_index("ix_edges_dst_model", "edges", ["dst", "model_id"])


def downgrade() -> None:
    op.drop_index("ix_edges_dst_model", table_name="edges")
    op.create_index("ix_edges_model_dst", "edges", ["model_id", "dst"])
