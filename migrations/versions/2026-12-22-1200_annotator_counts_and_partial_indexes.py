"""A next-query whose cost does not grow with the day's answers.

- ``annotator_counts``: each annotator's answered, served and served-and-full counts per
  project, which its "open" count read by counting all its annotations on every request
  (filled here from the annotations);
- ``ix_annotations_unanswered``: an annotator's unanswered leases, without its answers;
- ``ix_annotations_lease_until`` keeps only unanswered leases (answers keep their lease's end,
  so it held the last ten minutes' answers too);
- ``ix_annotations_answered``: an annotator's answers in the order they came;
- ``ix_queries_serving`` keeps only the pairs still asking for answers.

``ix_queries_serving`` (project, priority descending, created, id) held every query, so a
lease's scan passed all the pairs answered so far before it met an open one: its cost grew
with the day's answers (0.90 ms at 3000 answered pairs). Now partial, ``WHERE answered_count <
required_annotations``, the predicate the lease's candidates already test.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-22 12:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | Sequence[str] | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

COLUMNS = ["project_id", sa.text("priority DESC"), "created_at", "id"]
OPEN = sa.text("answered_count < required_annotations")


UNANSWERED = sa.text("choice IS NULL")


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table(
        "annotator_counts",
        sa.Column("annotator_id", sa.Uuid(), nullable=False),
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("answered", sa.Integer(), nullable=False),
        sa.Column("served", sa.Integer(), nullable=False),
        sa.Column("served_full", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["annotator_id"], ["annotators.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["project_id"], ["projects.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("annotator_id", "project_id"),
    )
    op.execute(
        "INSERT INTO annotator_counts (annotator_id, project_id, answered, served, served_full)"
        " SELECT a.annotator_id, q.project_id, count(a.choice),"
        " sum(CASE WHEN q.required_annotations > 0 THEN 1 ELSE 0 END),"
        " sum(CASE WHEN q.required_annotations > 0"
        " AND q.answered_count >= q.required_annotations THEN 1 ELSE 0 END)"
        " FROM annotations a JOIN queries q ON q.id = a.query_id"
        " GROUP BY a.annotator_id, q.project_id"
    )
    op.create_index(
        "ix_annotations_unanswered",
        "annotations",
        ["annotator_id", "lease_until"],
        unique=False,
        sqlite_where=UNANSWERED,
        postgresql_where=UNANSWERED,
    )
    op.drop_index("ix_annotations_lease_until", table_name="annotations")
    op.create_index(
        "ix_annotations_lease_until",
        "annotations",
        ["lease_until"],
        unique=False,
        sqlite_where=UNANSWERED,
        postgresql_where=UNANSWERED,
    )
    op.create_index(
        "ix_annotations_answered", "annotations", ["annotator_id", "answered_at"], unique=False
    )
    op.drop_index("ix_queries_serving", table_name="queries")
    op.create_index(
        "ix_queries_serving",
        "queries",
        COLUMNS,
        unique=False,
        sqlite_where=OPEN,
        postgresql_where=OPEN,
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_index("ix_queries_serving", table_name="queries")
    op.create_index("ix_queries_serving", "queries", COLUMNS, unique=False)
    op.drop_index("ix_annotations_answered", table_name="annotations")
    op.drop_index("ix_annotations_lease_until", table_name="annotations")
    op.create_index("ix_annotations_lease_until", "annotations", ["lease_until"], unique=False)
    op.drop_index("ix_annotations_unanswered", table_name="annotations")
    op.drop_table("annotator_counts")
