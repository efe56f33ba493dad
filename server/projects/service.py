"""Project and annotator operations (no commits: the unit of work commits)."""

from __future__ import annotations

import uuid

from sqlalchemy.orm import Session

from server.db.models import Annotator, Project, Role
from server.db.prepared import ByKey
from server.errors import Conflict, NotFound, Unauthorized
from server.projects import repository as repo
from server.projects.schemas import ProjectCreate, ProjectUpdate
from server.security import hash_token, new_token


def create_project(session: Session, data: ProjectCreate) -> Project:
    """Store a new project; the name must be unused."""
    if repo.project_by_name(session, data.name) is not None:
        raise Conflict(f"name: a project named {data.name!r} already exists")
    project = Project(**data.model_dump())
    session.add(project)
    session.flush()
    return project


def update_project(session: Session, project: Project, data: ProjectUpdate) -> Project:
    """Apply the changes (the guidelines)."""
    project.guidelines = data.guidelines
    session.flush()
    return project


def visible_projects(session: Session, caller: Annotator) -> list[Project]:
    """All projects for an admin, the annotator's own project otherwise."""
    if caller.role is Role.ADMIN:
        return repo.projects(session)
    return repo.projects(session, only=caller.project_id) if caller.project_id else []


_PROJECT = ByKey(Project)  # Session.get, without the ORM's per-call cost


def get_project(session: Session, project_id: uuid.UUID, caller: Annotator) -> Project:
    """The project, if the caller may see it; 404 otherwise (no existence leak)."""
    return visible_project(_PROJECT.get(session, project_id), project_id, caller)


def visible_project(project: Project | None, project_id: uuid.UUID, caller: Annotator) -> Project:
    """``project`` (read by ``project_id``), if it exists and the caller may see it; 404
    otherwise, the same answer for both (no existence leak)."""
    if project is None or (caller.role is not Role.ADMIN and caller.project_id != project_id):
        raise NotFound(f"project_id: no project {project_id}")
    return project


def create_annotator(
    session: Session, name: str, role: Role, project_id: uuid.UUID | None, token: str | None = None
) -> tuple[Annotator, str]:
    """A new token holder and its plain token (the only time it is available)."""
    token = token or new_token()
    digest = hash_token(token)
    if repo.annotator_by_token_hash(session, digest) is not None:
        raise Conflict("token: this token is already in use")
    annotator = Annotator(name=name, role=role, project_id=project_id, token_hash=digest)
    session.add(annotator)
    session.flush()
    return annotator, token


def project_annotators(session: Session, project_id: uuid.UUID) -> list[Annotator]:
    """A project's annotators, oldest first."""
    return repo.annotators_of(session, project_id)


def sign_in(session: Session, token: str) -> Annotator:
    """The token's holder; 401 for an unknown token."""
    annotator = repo.annotator_by_token_hash(session, hash_token(token))
    if annotator is None:
        raise Unauthorized("token: unknown token")
    return annotator
