"""ORM models: projects, annotators, trajectories, segments, queries, answers and revisions,
and the guidelines' example pairs."""

from __future__ import annotations

import enum
import uuid
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column, relationship

from server.db.base import Base, IDMixin, TimestampMixin, UTCDateTime


def _enum(cls: type[enum.Enum], name: str) -> sa.Enum:
    """A named SQL enum stored by value."""
    return sa.Enum(cls, name=name, values_callable=lambda e: [m.value for m in e])


class ObservationKind(enum.StrEnum):
    """Whether observations are state vectors or RGB images."""

    STATE = "state"
    IMAGE = "image"


class Role(enum.StrEnum):
    """What a token may do."""

    ADMIN = "admin"
    ANNOTATOR = "annotator"


class RenderStatus(enum.StrEnum):
    """Where a trajectory's video is."""

    NONE = "none"
    PENDING = "pending"
    READY = "ready"
    FAILED = "failed"


class PresentedOrder(enum.StrEnum):
    """Which segment was shown on the left: ``ab`` puts A left, ``ba`` puts B left."""

    AB = "ab"
    BA = "ba"


class Choice(enum.StrEnum):
    """The annotator's answer, in screen terms."""

    LEFT = "left"
    RIGHT = "right"
    EQUAL = "equal"
    BOTH_BAD = "both_bad"
    SKIP = "skip"


class Project(IDMixin, TimestampMixin, Base):
    """A labelling project: one task, one observation/action spec, one segment length."""

    __tablename__ = "projects"

    name: Mapped[str] = mapped_column(sa.String(200), nullable=False, unique=True)
    task_text: Mapped[str] = mapped_column(sa.Text, nullable=False)
    rationale_prompt: Mapped[str] = mapped_column(sa.Text, nullable=False)
    observation_kind: Mapped[ObservationKind] = mapped_column(
        _enum(ObservationKind, "observation_kind"), nullable=False
    )
    observation_shape: Mapped[list[int]] = mapped_column(sa.JSON, nullable=False)
    action_dim: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    segment_length: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    simulator: Mapped[str | None] = mapped_column(sa.String(200), nullable=True)
    # Markdown shown to annotators on their first visit and behind "?" (set by an admin).
    guidelines: Mapped[str] = mapped_column(sa.Text, nullable=False, server_default="")
    # Side in pixels of the videos: simulator re-renders are drawn at it, smaller uploaded frames
    # are enlarged to it by a whole factor (server.video.upscale_factor).
    render_size: Mapped[int] = mapped_column(sa.Integer, nullable=False, server_default="256")
    # Pairs that ask for labels (required_annotations > 0), kept by insert_queries, so that an
    # annotator's "open" count does not count the queue on every next-query.
    labelled_pair_count: Mapped[int] = mapped_column(sa.Integer, nullable=False, server_default="0")


class Annotator(IDMixin, TimestampMixin, Base):
    """A token holder: an admin, or an annotator of one project."""

    __tablename__ = "annotators"

    name: Mapped[str] = mapped_column(sa.String(200), nullable=False)
    role: Mapped[Role] = mapped_column(_enum(Role, "annotator_role"), nullable=False)
    token_hash: Mapped[str] = mapped_column(sa.String(64), nullable=False, unique=True)
    project_id: Mapped[uuid.UUID | None] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=True, index=True
    )


class Trajectory(IDMixin, TimestampMixin, Base):
    """One stored rollout: arrays (npz bytes), provenance, and its video's render state."""

    __tablename__ = "trajectories"
    __table_args__ = (sa.UniqueConstraint("project_id", "content_hash"),)

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    content_hash: Mapped[str] = mapped_column(sa.String(64), nullable=False)
    source: Mapped[str] = mapped_column(sa.String(500), nullable=False)
    length: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    arrays: Mapped[bytes] = mapped_column(sa.LargeBinary, nullable=False, deferred=True)
    has_states: Mapped[bool] = mapped_column(sa.Boolean, nullable=False)
    frames_hash: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    render_status: Mapped[RenderStatus] = mapped_column(
        _enum(RenderStatus, "render_status"), nullable=False
    )
    render_error: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    video_hash: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    # When the relay last re-sent a pending render (None: only the upload's send so far).
    render_sent_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    meta: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False)


class Segment(IDMixin, Base):
    """Steps ``[start, end)`` of a trajectory."""

    __tablename__ = "segments"
    __table_args__ = (
        sa.UniqueConstraint("trajectory_id", "start", "end"),
        sa.CheckConstraint('start >= 0 AND "end" > start', name="step_range"),
    )

    trajectory_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("trajectories.id", ondelete="CASCADE"), nullable=False, index=True
    )
    start: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    end: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    trajectory: Mapped[Trajectory] = relationship(lazy="raise")


SERVING_WHERE = "answered_count < required_annotations"
"""The pairs still asking for answers: the rows of the serving index (``ix_queries_serving``)."""


class Query(IDMixin, TimestampMixin, Base):
    """A pair of segments to compare, how it was chosen and how many labels it needs."""

    __tablename__ = "queries"
    __table_args__ = (
        # The serving order of lock_candidates, so a lease reads the head of the queue instead
        # of sorting every open pair (issue 18: next-query cost independent of the queue size).
        # Partial: the pairs whose answers have filled their quota leave it, so the head does
        # not fill with them as the day's answers come in (at 3000 answered, a lease's scan
        # took 0.90 ms through the full index, 0.33 through this one).
        sa.Index(
            "ix_queries_serving",
            "project_id",
            sa.desc("priority"),
            "created_at",
            "id",
            sqlite_where=sa.text(SERVING_WHERE),
            postgresql_where=sa.text(SERVING_WHERE),
        ),
    )

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    segment_a_id: Mapped[uuid.UUID] = mapped_column(sa.ForeignKey("segments.id"), nullable=False)
    segment_b_id: Mapped[uuid.UUID] = mapped_column(sa.ForeignKey("segments.id"), nullable=False)
    sampler: Mapped[str] = mapped_column(sa.String(50), nullable=False)
    acquisition_score: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    priority: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    required_annotations: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    # Annotations of this query with an answer (kept by the submit; answers are never removed).
    answered_count: Mapped[int] = mapped_column(sa.Integer, nullable=False, server_default="0")
    segment_a: Mapped[Segment] = relationship(foreign_keys=[segment_a_id], lazy="raise")
    segment_b: Mapped[Segment] = relationship(foreign_keys=[segment_b_id], lazy="raise")


UNANSWERED_WHERE = "choice IS NULL"
"""The rows of ``ix_annotations_unanswered``: leases without an answer."""


class Annotation(IDMixin, Base):
    """One annotator's assignment to a query: leased when served, answered when submitted.

    The lease lives here rather than on the query because a query that needs N labels is
    held by up to N annotators at once; the unique (query, annotator) pair is what makes
    "never served twice to one annotator" a schema guarantee.
    """

    __tablename__ = "annotations"
    __table_args__ = (
        sa.UniqueConstraint("query_id", "annotator_id"),
        sa.UniqueConstraint("annotator_id", "idempotency_key"),
        # The live leases (lease_until > now, unanswered) for the "open" count, without reading
        # the rest: answers keep their lease's end (an answer is revisable until then), so a
        # full index held the last ten minutes' answers too (6000 rows read a request at 6000
        # answers in ten minutes).
        sa.Index(
            "ix_annotations_lease_until",
            "lease_until",
            sqlite_where=sa.text(UNANSWERED_WHERE),
            postgresql_where=sa.text(UNANSWERED_WHERE),
        ),
        # An annotator's answers newest first (its last answer, the ones it may revise, the
        # pool a repeat is drawn from), without sorting all of them.
        sa.Index("ix_annotations_answered", "annotator_id", "answered_at"),
        # An annotator's unanswered leases (its outstanding one, the ones it holds), without
        # reading its answers, which grow all day.
        sa.Index(
            "ix_annotations_unanswered",
            "annotator_id",
            "lease_until",
            sqlite_where=sa.text(UNANSWERED_WHERE),
            postgresql_where=sa.text(UNANSWERED_WHERE),
        ),
    )

    query_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("queries.id", ondelete="CASCADE"), nullable=False, index=True
    )
    annotator_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("annotators.id", ondelete="CASCADE"), nullable=False, index=True
    )
    presented_order: Mapped[PresentedOrder] = mapped_column(
        _enum(PresentedOrder, "presented_order"), nullable=False
    )
    shown_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    lease_until: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    choice: Mapped[Choice | None] = mapped_column(_enum(Choice, "annotation_choice"), nullable=True)
    rationale: Mapped[str] = mapped_column(sa.Text, nullable=False, default="")
    answered_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    replays: Mapped[int] = mapped_column(sa.Integer, nullable=False, default=0)
    idempotency_key: Mapped[str | None] = mapped_column(sa.String(100), nullable=True)
    query: Mapped[Query] = relationship(lazy="raise")
    annotator: Mapped[Annotator] = relationship(lazy="raise")


class RationaleTerm(IDMixin, Base):
    """A rationale a project's annotators have written, with its use count (autocomplete)."""

    __tablename__ = "rationale_terms"
    __table_args__ = (sa.UniqueConstraint("project_id", "text"),)

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False
    )
    text: Mapped[str] = mapped_column(sa.String(500), nullable=False)
    uses: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    last_used_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)


class AnnotationRevision(IDMixin, Base):
    """An answer as it was before its annotator changed it (the annotation holds the latest)."""

    __tablename__ = "annotation_revisions"

    annotation_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("annotations.id", ondelete="CASCADE"), nullable=False, index=True
    )
    choice: Mapped[Choice] = mapped_column(_enum(Choice, "annotation_choice"), nullable=False)
    rationale: Mapped[str] = mapped_column(sa.Text, nullable=False)
    answered_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    revised_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)


class FullPairCount(Base):
    """One shard of a project's count of pairs whose answers fill their quota (answered_count
    >= required_annotations > 0); the count is the sum of the project's shards.

    Kept by the submit that fills a pair and by ``set_required_annotations``, each in the
    shard of its query (``query id mod FULL_PAIR_SHARDS``), so that an annotator's "open" count
    reads only its own annotations and the live leases. It was one column of the project's
    row: on PostgreSQL every answer that filled a pair then queued for that one row's lock
    until the answers before it had committed (5 of 20 connections waiting on it, measured;
    results/annotation/README.md). A shard may go below zero; the sum cannot.
    """

    __tablename__ = "full_pair_counts"

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), primary_key=True
    )
    shard: Mapped[int] = mapped_column(sa.Integer, primary_key=True)
    pairs: Mapped[int] = mapped_column(sa.Integer, nullable=False)


FULL_PAIR_SHARDS = 16


class AnnotatorCount(Base):
    """An annotator's counts in one project, which its progress ("open") reads instead of
    counting all its annotations on every next-query (that read grew with the day's answers:
    2.3 ms a request at 600 answers each).

    - ``answered``: its answered assignments (check queries included);
    - ``served``: the pairs that ask for labels (``required_annotations > 0``) ever served to it;
    - ``served_full``: of those, the pairs whose answers fill their quota.

    Kept by the lease and the answer, and by ``set_required_annotations`` (a pair that starts or
    stops asking for labels). The answer that fills a pair adds to every annotator it was
    served to. Written when the transaction commits, its last writes, the rows in order of
    annotator id, so that two answers filling pairs shared by the same annotators cannot
    deadlock on PostgreSQL (``server.annotation.repository.count_annotator``). A missing row
    counts zero.
    """

    __tablename__ = "annotator_counts"

    annotator_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("annotators.id", ondelete="CASCADE"), primary_key=True
    )
    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), primary_key=True
    )
    answered: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    served: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    served_full: Mapped[int] = mapped_column(sa.Integer, nullable=False)


class GuidelineExample(TimestampMixin, Base):
    """A query shown in the project's guidelines with its intended answer and reason.

    ``answer`` is in A/B terms (``a``, ``b``, ``equal``, ``both_bad``); the guidelines show A on
    the left. An example leaves the regular queue (its query's ``required_annotations`` is set
    to 0, the value it had kept here and put back when the example is removed): a pair whose
    answer every annotator was shown is no longer a question.
    """

    __tablename__ = "guideline_examples"

    query_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("queries.id", ondelete="CASCADE"), primary_key=True
    )
    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    position: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    answer: Mapped[str] = mapped_column(sa.String(16), nullable=False)
    rationale: Mapped[str] = mapped_column(sa.Text, nullable=False)
    required_annotations: Mapped[int] = mapped_column(sa.Integer, nullable=False)
