"""Queries of training runs and project training settings."""

from __future__ import annotations

import uuid

import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.db.training_models import ProjectTraining, TrainingRun


def runs_of(session: Session, project_id: uuid.UUID, limit: int) -> list[TrainingRun]:
    """The project's newest runs."""
    stmt = (
        sa.select(TrainingRun)
        .where(TrainingRun.project_id == project_id)
        .order_by(TrainingRun.created_at.desc(), TrainingRun.id)
        .limit(limit)
    )
    return list(session.scalars(stmt).all())


def count_runs(session: Session, project_id: uuid.UUID) -> int:
    """How many runs the project has."""
    stmt = sa.select(sa.func.count()).where(TrainingRun.project_id == project_id)
    return int(session.scalar(stmt) or 0)


def training_settings(session: Session, project_id: uuid.UUID) -> ProjectTraining | None:
    """The project's training row, if it has one."""
    return session.get(ProjectTraining, project_id)
