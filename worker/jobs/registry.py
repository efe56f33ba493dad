"""Registering a trained model: one transaction that marks the run succeeded, upserts its
version (keyed by run id) and, when it beats the active model, promotes it."""

from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.db.base import utcnow
from server.db.training_models import (
    ModelPromotion,
    ModelVersion,
    ProjectTraining,
    PromotionReason,
    TrainingRunStatus,
    active_version,
)
from worker.jobs.claims import Claim, assert_owned


@dataclass(frozen=True)
class TrainedModel:
    """What a finished attempt hands to the registry."""

    checkpoint: str  # relative to the data directory
    encoder: str
    method: str
    holdout_accuracy: float | None
    metrics: dict[str, Any]
    config: dict[str, Any]
    label_snapshot: dict[str, Any]
    beats_active: bool


def lock_project(session: Session, project_id: uuid.UUID) -> ProjectTraining:
    """The project's training row, locked (created with defaults on first use)."""
    stmt = sa.select(ProjectTraining).where(ProjectTraining.project_id == project_id)
    row = session.scalars(stmt.with_for_update()).first()
    if row is None:
        row = ProjectTraining(project_id=project_id, auto_promote=True, default_config={})
        session.add(row)
        session.flush()
    return row


AfterRegister = Callable[[Session, ProjectTraining, ModelVersion, bool], None]
"""Called inside the registering transaction: (session, settings, version, promoted)."""


def register(
    factory: sessionmaker[Session],
    claim: Claim,
    project_id: uuid.UUID,
    model: TrainedModel,
    after: AfterRegister | None = None,
) -> ModelVersion:
    """Register ``model`` for the claimed run; raises ``ClaimLost`` if the claim was lost.

    ``after`` runs in the same transaction, so what it writes (the queue refill) commits
    exactly when the run is marked succeeded, once per run.
    """
    with factory.begin() as session:
        settings = lock_project(session, project_id)
        run = assert_owned(session, claim)
        version = _upsert_version(session, run.id, project_id, model)
        run.status, run.finished_at = TrainingRunStatus.SUCCEEDED, utcnow()
        run.progress = {**run.progress, "version": version.version, "done": True}
        run.label_snapshot = model.label_snapshot
        promoted = settings.auto_promote and model.beats_active
        if promoted:
            session.add(
                ModelPromotion(
                    project_id=project_id, version_id=version.id, reason=PromotionReason.AUTO
                )
            )
        if after is not None:
            after(session, settings, version, promoted)
    return version


def _upsert_version(
    session: Session, run_id: uuid.UUID, project_id: uuid.UUID, model: TrainedModel
) -> ModelVersion:
    version = session.scalars(sa.select(ModelVersion).where(ModelVersion.run_id == run_id)).first()
    if version is None:
        latest = session.scalar(
            sa.select(sa.func.max(ModelVersion.version)).where(
                ModelVersion.project_id == project_id
            )
        )
        version = ModelVersion(run_id=run_id, project_id=project_id, version=(latest or 0) + 1)
        session.add(version)
    version.checkpoint, version.encoder, version.method = (
        model.checkpoint,
        model.encoder,
        model.method,
    )
    version.holdout_accuracy, version.metrics = model.holdout_accuracy, model.metrics
    version.config, version.label_snapshot = model.config, model.label_snapshot
    session.flush()
    return version


def current_version(session: Session, project_id: uuid.UUID) -> ModelVersion | None:
    """The project's active version, if any."""
    return session.scalars(active_version(project_id)).first()
