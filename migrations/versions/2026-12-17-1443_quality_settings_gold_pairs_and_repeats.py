"""Annotator quality: project check rates and exclusion, gold pairs, repeat checks.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 14:43:57.248239
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | Sequence[str] | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table(
        "project_quality",
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("gold_rate", sa.Float(), nullable=False),
        sa.Column("repeat_rate", sa.Float(), nullable=False),
        sa.Column("exclude_flagged", sa.Boolean(), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_project_quality_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("project_id", name=op.f("pk_project_quality")),
    )
    op.create_table(
        "gold_pairs",
        sa.Column("query_id", sa.Uuid(), nullable=False),
        sa.Column("label", sa.Float(), nullable=False),
        sa.Column("source", sa.Enum("admin", "returns", name="gold_source"), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["query_id"],
            ["queries.id"],
            name=op.f("fk_gold_pairs_query_id_queries"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("query_id", name=op.f("pk_gold_pairs")),
    )
    op.create_table(
        "repeat_checks",
        sa.Column("query_id", sa.Uuid(), nullable=False),
        sa.Column("original_id", sa.Uuid(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["original_id"],
            ["annotations.id"],
            name=op.f("fk_repeat_checks_original_id_annotations"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["query_id"],
            ["queries.id"],
            name=op.f("fk_repeat_checks_query_id_queries"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("query_id", name=op.f("pk_repeat_checks")),
        sa.UniqueConstraint("original_id", name=op.f("uq_repeat_checks_original_id")),
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_table("repeat_checks")
    op.drop_table("gold_pairs")
    op.drop_table("project_quality")
    # PostgreSQL keeps a named enum as a type after its table is dropped.
    sa.Enum(name="gold_source").drop(op.get_bind(), checkfirst=True)
