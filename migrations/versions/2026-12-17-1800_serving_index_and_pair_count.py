"""The queries' serving-order index and the projects' count of pairs that ask for labels.

The index (project, priority descending, created, id) lets a lease read the head of the queue;
the count lets an annotator's "open" figure be computed without counting the queue.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17 18:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | Sequence[str] | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    op.create_index(
        "ix_queries_serving",
        "queries",
        ["project_id", sa.text("priority DESC"), "created_at", "id"],
        unique=False,
    )
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("labelled_pair_count", sa.Integer(), nullable=False, server_default="0")
        )
    op.execute(
        "UPDATE projects SET labelled_pair_count = (SELECT count(*) FROM queries"
        " WHERE queries.project_id = projects.id AND queries.required_annotations > 0)"
    )


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("labelled_pair_count")
    op.drop_index("ix_queries_serving", table_name="queries")
