"""Initial schema: projects, annotators, trajectories, segments, queries, annotations.

Revision ID: 0001
Revises:
Create Date: 2026-12-13 11:17:42.517145
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Named SQL enums: PostgreSQL keeps them as types after their tables are dropped.
ENUMS = (
    "annotation_choice",
    "presented_order",
    "render_status",
    "annotator_role",
    "observation_kind",
)


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table(
        "projects",
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("task_text", sa.Text(), nullable=False),
        sa.Column("rationale_prompt", sa.Text(), nullable=False),
        sa.Column(
            "observation_kind", sa.Enum("state", "image", name="observation_kind"), nullable=False
        ),
        sa.Column("observation_shape", sa.JSON(), nullable=False),
        sa.Column("action_dim", sa.Integer(), nullable=False),
        sa.Column("segment_length", sa.Integer(), nullable=False),
        sa.Column("simulator", sa.String(length=200), nullable=True),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_projects")),
        sa.UniqueConstraint("name", name=op.f("uq_projects_name")),
    )
    op.create_table(
        "annotators",
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("role", sa.Enum("admin", "annotator", name="annotator_role"), nullable=False),
        sa.Column("token_hash", sa.String(length=64), nullable=False),
        sa.Column("project_id", sa.Uuid(), nullable=True),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_annotators_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_annotators")),
        sa.UniqueConstraint("token_hash", name=op.f("uq_annotators_token_hash")),
    )
    with op.batch_alter_table("annotators", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_annotators_project_id"), ["project_id"], unique=False)

    op.create_table(
        "rationale_terms",
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("text", sa.String(length=500), nullable=False),
        sa.Column("uses", sa.Integer(), nullable=False),
        sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_rationale_terms_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_rationale_terms")),
        sa.UniqueConstraint("project_id", "text", name=op.f("uq_rationale_terms_project_id_text")),
    )
    op.create_table(
        "trajectories",
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column("source", sa.String(length=500), nullable=False),
        sa.Column("length", sa.Integer(), nullable=False),
        sa.Column("arrays", sa.LargeBinary(), nullable=False),
        sa.Column("has_states", sa.Boolean(), nullable=False),
        sa.Column("frames_hash", sa.String(length=64), nullable=True),
        sa.Column(
            "render_status",
            sa.Enum("none", "pending", "ready", "failed", name="render_status"),
            nullable=False,
        ),
        sa.Column("render_error", sa.Text(), nullable=True),
        sa.Column("video_hash", sa.String(length=64), nullable=True),
        sa.Column("meta", sa.JSON(), nullable=False),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_trajectories_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_trajectories")),
        sa.UniqueConstraint(
            "project_id", "content_hash", name=op.f("uq_trajectories_project_id_content_hash")
        ),
    )
    with op.batch_alter_table("trajectories", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_trajectories_project_id"), ["project_id"], unique=False
        )

    op.create_table(
        "segments",
        sa.Column("trajectory_id", sa.Uuid(), nullable=False),
        sa.Column("start", sa.Integer(), nullable=False),
        sa.Column("end", sa.Integer(), nullable=False),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.CheckConstraint('start >= 0 AND "end" > start', name=op.f("ck_segments_step_range")),
        sa.ForeignKeyConstraint(
            ["trajectory_id"],
            ["trajectories.id"],
            name=op.f("fk_segments_trajectory_id_trajectories"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_segments")),
        sa.UniqueConstraint(
            "trajectory_id", "start", "end", name=op.f("uq_segments_trajectory_id_start_end")
        ),
    )
    with op.batch_alter_table("segments", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_segments_trajectory_id"), ["trajectory_id"], unique=False
        )

    op.create_table(
        "queries",
        sa.Column("project_id", sa.Uuid(), nullable=False),
        sa.Column("segment_a_id", sa.Uuid(), nullable=False),
        sa.Column("segment_b_id", sa.Uuid(), nullable=False),
        sa.Column("sampler", sa.String(length=50), nullable=False),
        sa.Column("acquisition_score", sa.Float(), nullable=True),
        sa.Column("priority", sa.Integer(), nullable=False),
        sa.Column("required_annotations", sa.Integer(), nullable=False),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["project_id"],
            ["projects.id"],
            name=op.f("fk_queries_project_id_projects"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["segment_a_id"], ["segments.id"], name=op.f("fk_queries_segment_a_id_segments")
        ),
        sa.ForeignKeyConstraint(
            ["segment_b_id"], ["segments.id"], name=op.f("fk_queries_segment_b_id_segments")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_queries")),
    )
    with op.batch_alter_table("queries", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_queries_project_id"), ["project_id"], unique=False)

    op.create_table(
        "annotations",
        sa.Column("query_id", sa.Uuid(), nullable=False),
        sa.Column("annotator_id", sa.Uuid(), nullable=False),
        sa.Column("presented_order", sa.Enum("ab", "ba", name="presented_order"), nullable=False),
        sa.Column("shown_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("lease_until", sa.DateTime(timezone=True), nullable=False),
        sa.Column(
            "choice",
            sa.Enum("left", "right", "equal", "both_bad", "skip", name="annotation_choice"),
            nullable=True,
        ),
        sa.Column("rationale", sa.Text(), nullable=False),
        sa.Column("answered_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("replays", sa.Integer(), nullable=False),
        sa.Column("idempotency_key", sa.String(length=100), nullable=True),
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.ForeignKeyConstraint(
            ["annotator_id"],
            ["annotators.id"],
            name=op.f("fk_annotations_annotator_id_annotators"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["query_id"],
            ["queries.id"],
            name=op.f("fk_annotations_query_id_queries"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_annotations")),
        sa.UniqueConstraint(
            "annotator_id",
            "idempotency_key",
            name=op.f("uq_annotations_annotator_id_idempotency_key"),
        ),
        sa.UniqueConstraint(
            "query_id", "annotator_id", name=op.f("uq_annotations_query_id_annotator_id")
        ),
    )
    with op.batch_alter_table("annotations", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_annotations_annotator_id"), ["annotator_id"], unique=False
        )
        batch_op.create_index(batch_op.f("ix_annotations_query_id"), ["query_id"], unique=False)


def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table("annotations", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_annotations_query_id"))
        batch_op.drop_index(batch_op.f("ix_annotations_annotator_id"))

    op.drop_table("annotations")
    with op.batch_alter_table("queries", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_queries_project_id"))

    op.drop_table("queries")
    with op.batch_alter_table("segments", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_segments_trajectory_id"))

    op.drop_table("segments")
    with op.batch_alter_table("trajectories", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_trajectories_project_id"))

    op.drop_table("trajectories")
    op.drop_table("rationale_terms")
    with op.batch_alter_table("annotators", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_annotators_project_id"))

    op.drop_table("annotators")
    op.drop_table("projects")
    bind = op.get_bind()
    for name in ENUMS:
        sa.Enum(name=name).drop(bind, checkfirst=True)
