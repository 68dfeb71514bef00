"""edges hash-partitioned by model_id on PostgreSQL (8 partitions); SQLite unchanged

Every statement qstore runs on ``edges`` names one ``model_id``, so each touches one
partition: smaller indexes to maintain on ingest, vacuum and reindex per partition. Measured
against the plain table before adopting it (``qstore bench partitions``, docs/SCALING.md):
no step costs 10% more. SQLite has no partitions; its table stays as it is.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-16
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

PARTITIONS = 8
COLUMNS = "model_id, src, action, dst, q, reward, visits, rewards"
# the columns as 0001–0007 left them, in their order
DEFINITION = (
    "model_id INTEGER NOT NULL, src BIGINT NOT NULL, action INTEGER NOT NULL,"
    " dst BIGINT NOT NULL, q DOUBLE PRECISION, reward DOUBLE PRECISION, visits BIGINT NOT NULL,"
    " rewards BYTEA, CONSTRAINT {name}_pkey PRIMARY KEY (model_id, src, action, dst),"
    " CONSTRAINT {name}_model_id_fkey FOREIGN KEY (model_id) REFERENCES models (id)"
    " ON DELETE CASCADE"
)


def _replace_edges(partitioned: bool) -> None:
    """Copy ``edges`` into a table of the other layout under a temporary name, drop the old
    one, and give the new one its names (table, key, indexes) back."""
    new = "edges_partitioned" if partitioned else "edges_plain"
    op.execute(f"CREATE TABLE {new} ({DEFINITION.format(name=new)})"
               + (" PARTITION BY HASH (model_id)" if partitioned else ""))
    if partitioned:
        for i in range(PARTITIONS):
            op.execute(f"CREATE TABLE edges_p{i} PARTITION OF {new}"
                       f" FOR VALUES WITH (MODULUS {PARTITIONS}, REMAINDER {i})")
    op.execute(f"INSERT INTO {new} ({COLUMNS}) SELECT {COLUMNS} FROM edges")
    op.execute("DROP TABLE edges")  # its indexes go with it; the partitions, on downgrade
    op.execute(f"ALTER TABLE {new} RENAME TO edges")
    op.execute(f"ALTER TABLE edges RENAME CONSTRAINT {new}_pkey TO edges_pkey")
    op.execute(f"ALTER TABLE edges RENAME CONSTRAINT {new}_model_id_fkey TO edges_model_id_fkey")
    op.execute("CREATE INDEX ix_edges_src_dst_model ON edges (src, dst, model_id)")
    op.execute("CREATE INDEX ix_edges_model_dst ON edges (model_id, dst)")
    op.execute("ANALYZE edges")


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        _replace_edges(partitioned=True)


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        _replace_edges(partitioned=False)
