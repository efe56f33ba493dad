"""Routes: list a project's model versions, promote one, roll back."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Path

from server.deps import AdminDep, SessionDep
from server.fields import MAX_INT32
from server.registry import service
from server.registry.schemas import ModelVersionList, ModelVersionRead

router = APIRouter(tags=["models"])
# Version numbers are 32-bit in the schema: larger ones name nothing and are refused as such.
VersionPath = Annotated[int, Path(ge=1, le=MAX_INT32, description="the version number")]


@router.get("/projects/{project_id}/models", response_model=ModelVersionList)
def list_model_versions(
    project_id: uuid.UUID, session: SessionDep, admin: AdminDep
) -> ModelVersionList:
    """The project's model versions with metrics, config and label snapshot (admin)."""
    return service.list_versions(session, project_id, admin)


@router.post("/projects/{project_id}/models/{version}/promote", response_model=ModelVersionRead)
def promote_model_version(
    project_id: uuid.UUID, version: VersionPath, session: SessionDep, admin: AdminDep
) -> ModelVersionRead:
    """Make a version the active model by hand (admin)."""
    return service.promote(session, project_id, version, admin)


@router.post("/projects/{project_id}/models/rollback", response_model=ModelVersionRead)
def roll_back_model(
    project_id: uuid.UUID, session: SessionDep, admin: AdminDep
) -> ModelVersionRead:
    """Undo the newest promotion; returns the version active again (admin)."""
    return service.roll_back(session, project_id, admin)


@router.post(
    "/projects/{project_id}/models/{version}/evaluate",
    response_model=ModelVersionRead,
    status_code=202,
)
def evaluate_model_version(
    project_id: uuid.UUID, version: VersionPath, session: SessionDep, admin: AdminDep
) -> ModelVersionRead:
    """Queue a re-measurement on the held-out labels now (admin); see ``metrics.evaluations``."""
    return service.request_evaluation(session, project_id, version, admin)
