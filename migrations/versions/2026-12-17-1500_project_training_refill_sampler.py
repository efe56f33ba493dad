"""Project training settings: the sampler and size of the queue refill after each run.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 15:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | Sequence[str] | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    with op.batch_alter_table("project_training", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("sampler", sa.String(length=64), nullable=False, server_default="uniform")
        )
        batch_op.add_column(
            sa.Column("refill_pairs", sa.Integer(), nullable=False, server_default="0")
        )


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("project_training", schema=None) as batch_op:
        batch_op.drop_column("refill_pairs")
        batch_op.drop_column("sampler")
