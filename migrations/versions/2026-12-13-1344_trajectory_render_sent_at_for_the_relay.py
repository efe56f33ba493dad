"""Trajectories: when the worker's relay last re-sent a pending render.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 13:44:44.324050
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    with op.batch_alter_table("trajectories", schema=None) as batch_op:
        batch_op.add_column(sa.Column("render_sent_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("trajectories", schema=None) as batch_op:
        batch_op.drop_column("render_sent_at")
