"""Trajectory queries."""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from datetime import datetime

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from server.db.models import RenderStatus, Trajectory


def trajectory_by_hash(
    session: Session, project_id: uuid.UUID, content_hash: str
) -> Trajectory | None:
    """The project's trajectory with this content hash."""
    stmt = select(Trajectory).where(
        Trajectory.project_id == project_id, Trajectory.content_hash == content_hash
    )
    return session.scalar(stmt)


def trajectories_of(session: Session, project_id: uuid.UUID) -> list[Trajectory]:
    """A project's trajectories, oldest first."""
    stmt = select(Trajectory).where(Trajectory.project_id == project_id)
    return list(session.scalars(stmt.order_by(Trajectory.created_at, Trajectory.id)))


def renderable_lengths(session: Session, project_id: uuid.UUID) -> list[tuple[uuid.UUID, int]]:
    """(id, length) of the project's trajectories that have, or will have, a video.

    In content order (by hash), so a seeded sampler draws the same pairs from the same data in
    any project, whatever the upload order or the random ids.
    """
    stmt = select(Trajectory.id, Trajectory.length).where(
        Trajectory.project_id == project_id, Trajectory.render_status != RenderStatus.NONE
    )
    stmt = stmt.order_by(Trajectory.content_hash)
    return [(row.id, row.length) for row in session.execute(stmt)]


def pending_ids(session: Session) -> list[uuid.UUID]:
    """Trajectories whose render has not finished."""
    stmt = select(Trajectory.id).where(Trajectory.render_status == RenderStatus.PENDING)
    return list(session.scalars(stmt))


def pending_unsent_ids(session: Session, cutoff: datetime) -> list[uuid.UUID]:
    """Pending trajectories last sent (at upload, or by the relay) before ``cutoff``."""
    last_sent = func.coalesce(Trajectory.render_sent_at, Trajectory.created_at)
    stmt = select(Trajectory.id).where(
        Trajectory.render_status == RenderStatus.PENDING, last_sent < cutoff
    )
    return list(session.scalars(stmt.order_by(Trajectory.created_at, Trajectory.id)))


def mark_render_sent(session: Session, traj_id: uuid.UUID, when: datetime) -> None:
    """Record that the trajectory's render was sent at ``when``."""
    session.execute(update(Trajectory).where(Trajectory.id == traj_id).values(render_sent_at=when))


def arrays_of(session: Session, ids: Iterable[uuid.UUID]) -> dict[uuid.UUID, bytes]:
    """The stored array blobs, by trajectory id."""
    stmt = select(Trajectory.id, Trajectory.arrays).where(Trajectory.id.in_(list(ids)))
    return {row.id: row.arrays for row in session.execute(stmt)}


def status_counts(session: Session, project_id: uuid.UUID) -> dict[str, int]:
    """How many of the project's trajectories are in each render status."""
    stmt = (
        select(Trajectory.render_status, func.count())
        .where(Trajectory.project_id == project_id)
        .group_by(Trajectory.render_status)
    )
    return {status.value: int(n) for status, n in session.execute(stmt)}
