"""Project and annotator queries."""

from __future__ import annotations

import uuid

from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from server.db.models import Annotator, Project


def project_by_name(session: Session, name: str) -> Project | None:
    """The project with this name."""
    return session.scalar(select(Project).where(Project.name == name))


def projects(session: Session, only: uuid.UUID | None = None) -> list[Project]:
    """All projects (or just ``only``), oldest first."""
    stmt = select(Project).order_by(Project.created_at, Project.name)
    if only is not None:
        stmt = stmt.where(Project.id == only)
    return list(session.scalars(stmt))


_BY_TOKEN = select(Annotator).where(
    Annotator.token_hash == bindparam("token_hash", type_=Annotator.token_hash.type)
)  # built once: every request runs it


def annotator_by_token_hash(session: Session, token_hash: str) -> Annotator | None:
    """The holder of the token with this digest."""
    return session.scalar(_BY_TOKEN, {"token_hash": token_hash})


def annotators_of(session: Session, project_id: uuid.UUID) -> list[Annotator]:
    """A project's annotators, oldest first."""
    stmt = select(Annotator).where(Annotator.project_id == project_id)
    return list(session.scalars(stmt.order_by(Annotator.created_at)))
