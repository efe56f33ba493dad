"""Routes: request training runs, read their progress, set a project's training triggers."""

from __future__ import annotations

import uuid

from fastapi import APIRouter, Query

from server.deps import AdminDep, SessionDep
from server.training import service
from server.training.schemas import (
    TrainingRunCreate,
    TrainingRunList,
    TrainingRunRead,
    TrainingSettings,
)

router = APIRouter(tags=["training"])


@router.post(
    "/projects/{project_id}/training-runs", response_model=TrainingRunRead, status_code=202
)
def create_training_run(
    project_id: uuid.UUID, body: TrainingRunCreate, session: SessionDep, admin: AdminDep
) -> TrainingRunRead:
    """Queue a training run on the project's labels (admin); the worker picks it up."""
    return TrainingRunRead.model_validate(service.create_run(session, project_id, body, admin))


@router.get("/projects/{project_id}/training-runs", response_model=TrainingRunList)
def list_training_runs(
    project_id: uuid.UUID,
    session: SessionDep,
    admin: AdminDep,
    limit: int = Query(default=50, ge=1, le=500),
) -> TrainingRunList:
    """The project's runs, newest first (admin)."""
    runs, total = service.list_runs(session, project_id, admin, limit)
    return TrainingRunList(items=[TrainingRunRead.model_validate(r) for r in runs], total=total)


@router.get("/training-runs/{run_id}", response_model=TrainingRunRead)
def read_training_run(run_id: uuid.UUID, session: SessionDep, admin: AdminDep) -> TrainingRunRead:
    """One run: status, progress, label snapshot, error (admin)."""
    return TrainingRunRead.model_validate(service.get_run(session, run_id, admin))


@router.get("/projects/{project_id}/training-settings", response_model=TrainingSettings)
def read_training_settings(
    project_id: uuid.UUID, session: SessionDep, admin: AdminDep
) -> TrainingSettings:
    """When the project trains by itself (admin)."""
    return service.read_settings(session, project_id, admin)


@router.put("/projects/{project_id}/training-settings", response_model=TrainingSettings)
def write_training_settings(
    project_id: uuid.UUID, body: TrainingSettings, session: SessionDep, admin: AdminDep
) -> TrainingSettings:
    """Set ``train_every`` N labels, auto-promotion and the defaults of triggered runs (admin)."""
    return service.write_settings(session, project_id, body, admin)
