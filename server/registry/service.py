"""Registry operations: list, promote by hand, roll back (the unit of work commits)."""

from __future__ import annotations

import uuid

from sqlalchemy.orm import Session

from server.db.base import utcnow
from server.db.models import Annotator, Project
from server.db.training_models import ModelPromotion, ModelVersion, PromotionReason
from server.errors import Conflict, NotFound
from server.jobs import enqueue
from server.projects.service import get_project
from server.registry import repository as repo
from server.registry.schemas import ModelVersionList, ModelVersionRead

# The worker's task name; the server names it and never imports the worker.
EVALUATE_MODEL = "recouple.evaluate_model"


def _read(version: ModelVersion, active: ModelVersion | None) -> ModelVersionRead:
    out = ModelVersionRead.model_validate(version)
    out.active = active is not None and active.id == version.id
    return out


def list_versions(session: Session, project_id: uuid.UUID, caller: Annotator) -> ModelVersionList:
    """Every version of the project, newest first, flagged active or not."""
    project = get_project(session, project_id, caller)
    active = repo.active(session, project.id)
    items = [_read(v, active) for v in repo.versions_of(session, project.id)]
    number = active.version if active is not None else None
    return ModelVersionList(items=items, total=len(items), active_version=number)


def _version(
    session: Session, project_id: uuid.UUID, number: int, caller: Annotator
) -> tuple[Project, ModelVersion]:
    """The caller's project and its version ``number`` (404 naming the version if none)."""
    project = get_project(session, project_id, caller)
    version = repo.version_by_number(session, project.id, number)
    if version is None:
        raise NotFound(f"version: project has no model version {number}")
    return project, version


def promote(
    session: Session, project_id: uuid.UUID, number: int, caller: Annotator
) -> ModelVersionRead:
    """Make version ``number`` the active model (scoring switches on its next request)."""
    project, version = _version(session, project_id, number, caller)
    repo.live_promotions(session, project.id, 1)  # lock: promotions are ordered
    session.add(
        ModelPromotion(project_id=project.id, version_id=version.id, reason=PromotionReason.MANUAL)
    )
    session.flush()
    return _read(version, version)


def roll_back(session: Session, project_id: uuid.UUID, caller: Annotator) -> ModelVersionRead:
    """Undo the newest promotion: the version active before it is active again."""
    project = get_project(session, project_id, caller)
    live = repo.live_promotions(session, project.id, 2)
    if len(live) < 2:
        raise Conflict("version: there is no earlier promoted version to roll back to")
    live[0].rolled_back_at = utcnow()
    session.flush()
    previous = session.get_one(ModelVersion, live[1].version_id)
    return _read(previous, previous)


def request_evaluation(
    session: Session, project_id: uuid.UUID, number: int, caller: Annotator
) -> ModelVersionRead:
    """Queue a re-measurement of version ``number`` on the project's held-out labels."""
    project, version = _version(session, project_id, number, caller)
    enqueue(session, EVALUATE_MODEL, {"version_id": str(version.id)})
    return _read(version, repo.active(session, project.id))
