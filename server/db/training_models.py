"""ORM models of the reward-model lifecycle: training runs, model versions, promotions, keys.

A run is a small state machine (``queued → running → succeeded | failed``) whose transitions
are compare-and-set updates, so two workers never train the same attempt: a worker owns a run
only while its ``claim_token`` is the one stored, and it keeps ``heartbeat_at`` fresh while it
trains. A model version is registered in the same transaction that marks its run succeeded,
keyed by the run id, so a redelivered task can never register a second version.
"""

from __future__ import annotations

import enum
import uuid
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from server.db.base import Base, IDMixin, TimestampMixin, UTCDateTime, utcnow


def _enum(cls: type[enum.Enum], name: str) -> sa.Enum:
    return sa.Enum(cls, name=name, values_callable=lambda e: [m.value for m in e])


class TrainingRunStatus(enum.StrEnum):
    """Where a training run is."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


class TrainingTrigger(enum.StrEnum):
    """Why a run was created."""

    MANUAL = "manual"
    LABELS = "labels"


class PromotionReason(enum.StrEnum):
    """How a version became the project's active model."""

    AUTO = "auto"
    MANUAL = "manual"


class ProjectTraining(Base):
    """Per-project training settings; its row is also the lock that orders registrations."""

    __tablename__ = "project_training"

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), primary_key=True
    )
    train_every: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    auto_promote: Mapped[bool] = mapped_column(sa.Boolean, nullable=False, default=True)
    default_config: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False, default=dict)
    # After each successful run the worker proposes ``refill_pairs`` pairs (0: none) with this
    # sampler, from the version the run trained, promoted or not (``worker.jobs.refill``).
    sampler: Mapped[str] = mapped_column(
        sa.String(64), nullable=False, default="uniform", server_default="uniform"
    )
    refill_pairs: Mapped[int] = mapped_column(
        sa.Integer, nullable=False, default=0, server_default="0"
    )


class TrainingRun(IDMixin, TimestampMixin, Base):
    """One request to train a reward model on a project's labels, and what became of it."""

    __tablename__ = "training_runs"
    __table_args__ = (sa.UniqueConstraint("project_id", "trigger_label_count"),)

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    status: Mapped[TrainingRunStatus] = mapped_column(
        _enum(TrainingRunStatus, "training_run_status"), nullable=False, index=True
    )
    trigger: Mapped[TrainingTrigger] = mapped_column(
        _enum(TrainingTrigger, "training_trigger"), nullable=False
    )
    # Label-triggered runs record the label count that fired them: the unique constraint
    # makes "one run per threshold" hold even when several relays see it at once.
    trigger_label_count: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    config: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False)
    encoder: Mapped[str] = mapped_column(sa.String(500), nullable=False)
    holdout_fraction: Mapped[float] = mapped_column(sa.Float, nullable=False)
    attempts: Mapped[int] = mapped_column(sa.Integer, nullable=False, default=0)
    max_attempts: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    claim_token: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    worker: Mapped[str | None] = mapped_column(sa.String(200), nullable=True)
    dispatched_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    progress: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False, default=dict)
    label_snapshot: Mapped[dict[str, Any] | None] = mapped_column(sa.JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(sa.Text, nullable=True)


class ModelVersion(IDMixin, TimestampMixin, Base):
    """A registered reward model: its checkpoint, metrics, config and label snapshot."""

    __tablename__ = "model_versions"
    __table_args__ = (sa.UniqueConstraint("project_id", "version"),)

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    run_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("training_runs.id", ondelete="CASCADE"), nullable=False, unique=True
    )
    version: Mapped[int] = mapped_column(sa.Integer, nullable=False)
    checkpoint: Mapped[str] = mapped_column(sa.String(1000), nullable=False)
    encoder: Mapped[str] = mapped_column(sa.String(500), nullable=False)
    method: Mapped[str] = mapped_column(sa.String(100), nullable=False)
    holdout_accuracy: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    metrics: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False)
    config: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False)
    label_snapshot: Mapped[dict[str, Any]] = mapped_column(sa.JSON, nullable=False)


class ModelPromotion(IDMixin, TimestampMixin, Base):
    """One promotion; the newest not rolled back names the project's active version."""

    __tablename__ = "model_promotions"

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    version_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("model_versions.id", ondelete="CASCADE"), nullable=False
    )
    reason: Mapped[PromotionReason] = mapped_column(
        _enum(PromotionReason, "promotion_reason"), nullable=False
    )
    rolled_back_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class ScoringKey(IDMixin, TimestampMixin, Base):
    """An API key that may score trajectories with one project's active model."""

    __tablename__ = "scoring_keys"

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), nullable=False, index=True
    )
    name: Mapped[str] = mapped_column(sa.String(200), nullable=False)
    token_hash: Mapped[str] = mapped_column(sa.String(64), nullable=False, unique=True)


def active_version(project_id: uuid.UUID) -> sa.Select[ModelVersion]:
    """The version named by the project's newest promotion that was not rolled back."""
    return (
        sa.select(ModelVersion)
        .join(ModelPromotion, ModelPromotion.version_id == ModelVersion.id)
        .where(ModelPromotion.project_id == project_id, ModelPromotion.rolled_back_at.is_(None))
        .order_by(ModelPromotion.created_at.desc(), ModelPromotion.id.desc())
        .limit(1)
    )


DEFAULT_ENCODER = "minilm"
DEFAULT_HOLDOUT_FRACTION = 0.2
DEFAULT_MAX_ATTEMPTS = 3


def new_run(
    project_id: uuid.UUID,
    trigger: TrainingTrigger,
    request: dict[str, Any],
    *,
    trigger_label_count: int | None = None,
) -> TrainingRun:
    """A queued run from a request ``{config, encoder, holdout_fraction, max_attempts}``."""
    return TrainingRun(
        project_id=project_id,
        status=TrainingRunStatus.QUEUED,
        trigger=trigger,
        trigger_label_count=trigger_label_count,
        config=dict(request.get("config") or {}),
        encoder=str(request.get("encoder") or DEFAULT_ENCODER),
        holdout_fraction=float(request.get("holdout_fraction", DEFAULT_HOLDOUT_FRACTION)),
        max_attempts=int(request.get("max_attempts", DEFAULT_MAX_ATTEMPTS)),
        attempts=0,
        progress={},
        dispatched_at=utcnow(),
    )
