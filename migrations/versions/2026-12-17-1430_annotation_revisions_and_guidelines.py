"""Annotation revisions (a changed answer keeps its history); project guidelines, render size.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 14:30:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# The enum type exists already (annotations.choice): reuse it, never create or drop it here.
CHOICES = ("left", "right", "equal", "both_bad", "skip")
CHOICE = sa.Enum(*CHOICES, name="annotation_choice").with_variant(
    postgresql.ENUM(name="annotation_choice", create_type=False), "postgresql"
)


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table(
        "annotation_revisions",
        sa.Column("annotation_id", sa.Uuid(), nullable=False),
        sa.Column("choice", CHOICE, nullable=False),
        sa.Column("rationale", sa.Text(), nullable=False),
        sa.Column("answered_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revised_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.ForeignKeyConstraint(
            ["annotation_id"],
            ["annotations.id"],
            name=op.f("fk_annotation_revisions_annotation_id_annotations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_annotation_revisions")),
    )
    with op.batch_alter_table("annotation_revisions", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_annotation_revisions_annotation_id"), ["annotation_id"], unique=False
        )
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.add_column(sa.Column("guidelines", sa.Text(), server_default="", nullable=False))
        batch_op.add_column(
            sa.Column("render_size", sa.Integer(), server_default="256", nullable=False)
        )


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("projects", schema=None) as batch_op:
        batch_op.drop_column("render_size")
        batch_op.drop_column("guidelines")
    with op.batch_alter_table("annotation_revisions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_annotation_revisions_annotation_id"))
    op.drop_table("annotation_revisions")
