"""Queries of model versions and promotions."""

from __future__ import annotations

import uuid

import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.db.training_models import ModelPromotion, ModelVersion, active_version


def versions_of(session: Session, project_id: uuid.UUID) -> list[ModelVersion]:
    """The project's versions, newest first."""
    stmt = (
        sa.select(ModelVersion)
        .where(ModelVersion.project_id == project_id)
        .order_by(ModelVersion.version.desc())
    )
    return list(session.scalars(stmt).all())


def version_by_number(session: Session, project_id: uuid.UUID, number: int) -> ModelVersion | None:
    """Version ``number`` of the project."""
    stmt = sa.select(ModelVersion).where(
        ModelVersion.project_id == project_id, ModelVersion.version == number
    )
    return session.scalars(stmt).first()


def active(session: Session, project_id: uuid.UUID) -> ModelVersion | None:
    """The project's active version."""
    return session.scalars(active_version(project_id)).first()


def live_promotions(session: Session, project_id: uuid.UUID, limit: int) -> list[ModelPromotion]:
    """The newest promotions not rolled back, newest first, locked for this transaction."""
    stmt = (
        sa.select(ModelPromotion)
        .where(ModelPromotion.project_id == project_id, ModelPromotion.rolled_back_at.is_(None))
        .order_by(ModelPromotion.created_at.desc(), ModelPromotion.id.desc())
        .limit(limit)
        .with_for_update()
    )
    return list(session.scalars(stmt).all())
