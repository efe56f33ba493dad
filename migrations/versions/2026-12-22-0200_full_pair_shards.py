"""Full-pair counts in shards: the project's count of filled pairs leaves its row.

Every answer that filled a pair incremented ``projects.full_pair_count``; on PostgreSQL the
answers then queued on the project row's lock. The count is now the sum of a few rows per
project (``full_pair_counts``, one per shard of query ids), carried over into shard 0.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-22 02:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | Sequence[str] | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table(
        "full_pair_counts",
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("shard", sa.Integer(), nullable=False),
        sa.Column("pairs", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["project_id"], ["projects.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("project_id", "shard"),
    )
    op.execute(
        "INSERT INTO full_pair_counts (project_id, shard, pairs)"
        " SELECT id, 0, full_pair_count FROM projects"
    )
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("full_pair_count")


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("full_pair_count", sa.Integer(), nullable=False, server_default="0")
        )
    op.execute(
        "UPDATE projects SET full_pair_count = (SELECT coalesce(sum(pairs), 0)"
        " FROM full_pair_counts WHERE full_pair_counts.project_id = projects.id)"
    )
    op.drop_table("full_pair_counts")
