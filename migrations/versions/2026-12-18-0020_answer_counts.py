"""Answer counts: each query's answers and each project's pairs whose quota is answered.

With them (and an index on the leases' end) an annotator's "open" count reads only its own
annotations and the live leases, not every answer of the project.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-18 00:20:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | Sequence[str] | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    with op.batch_alter_table("queries", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("answered_count", sa.Integer(), nullable=False, server_default="0")
        )
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("full_pair_count", sa.Integer(), nullable=False, server_default="0")
        )
    op.create_index("ix_annotations_lease_until", "annotations", ["lease_until"], unique=False)
    op.execute(
        "UPDATE queries SET answered_count = (SELECT count(*) FROM annotations"
        " WHERE annotations.query_id = queries.id AND annotations.choice IS NOT NULL)"
    )
    op.execute(
        "UPDATE projects SET full_pair_count = (SELECT count(*) FROM queries"
        " WHERE queries.project_id = projects.id AND queries.required_annotations > 0"
        " AND queries.answered_count >= queries.required_annotations)"
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_index("ix_annotations_lease_until", table_name="annotations")
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("full_pair_count")
    with op.batch_alter_table("queries", schema=None) as batch_op:
        batch_op.drop_column("answered_count")
