"""Training-run operations (no commits: the unit of work commits, then sends the job)."""

from __future__ import annotations

import uuid

from sqlalchemy.orm import Session

from recouple_core.config import TrainConfig
from server.db.models import Annotator
from server.db.training_models import (
    ProjectTraining,
    TrainingRun,
    TrainingTrigger,
    new_run,
)
from server.errors import InvalidInput, NotFound
from server.jobs import enqueue
from server.projects.service import get_project
from server.training import repository as repo
from server.training.schemas import TrainingRunCreate, TrainingSettings

# The worker's task name; the server names it and never imports the worker.
TRAIN_REWARD_MODEL = "recouple.train_reward_model"
ENSEMBLE_SIZE = "ensemble_size"  # the run config's key for TrainingRunCreate.ensemble_size


def checked_request(body: TrainingRunCreate) -> dict[str, object]:
    """The request as stored on the run, with ``config`` validated by TrainConfig."""
    config = dict(body.config)
    if body.method is not None:
        config["method"] = body.method
    if ENSEMBLE_SIZE in config:
        raise InvalidInput("config", f"{ENSEMBLE_SIZE} is a field of the request, not of config")
    try:
        # "auto" stands for the method chosen from the labels when the run starts.
        TrainConfig.from_dict({**config, "method": config.get("method") or "bt-multi"})
    except ValueError as exc:
        field = "method" if "method" in str(exc) else "config"
        raise InvalidInput(field, str(exc).removeprefix("TrainConfig: ")) from exc
    if body.ensemble_size > 1:  # stored in the run's config, as the worker reads it
        config[ENSEMBLE_SIZE] = body.ensemble_size
    return {**body.model_dump(exclude={"method", "ensemble_size"}), "config": config}


def create_run(
    session: Session, project_id: uuid.UUID, body: TrainingRunCreate, caller: Annotator
) -> TrainingRun:
    """Queue a run; its job is sent once the request's transaction commits."""
    project = get_project(session, project_id, caller)
    run = new_run(project.id, TrainingTrigger.MANUAL, checked_request(body))
    session.add(run)
    session.flush()
    enqueue(session, TRAIN_REWARD_MODEL, {"run_id": str(run.id)})
    return run


def get_run(session: Session, run_id: uuid.UUID, caller: Annotator) -> TrainingRun:
    """A run of a project the caller may see."""
    run = session.get(TrainingRun, run_id)
    if run is None:
        raise NotFound(f"run_id: no training run {run_id}")
    get_project(session, run.project_id, caller)
    return run


def list_runs(
    session: Session, project_id: uuid.UUID, caller: Annotator, limit: int
) -> tuple[list[TrainingRun], int]:
    """The project's newest runs and their total count."""
    project = get_project(session, project_id, caller)
    return repo.runs_of(session, project.id, limit), repo.count_runs(session, project.id)


def read_settings(session: Session, project_id: uuid.UUID, caller: Annotator) -> TrainingSettings:
    """The project's training settings (defaults when never set)."""
    project = get_project(session, project_id, caller)
    row = repo.training_settings(session, project.id)
    if row is None:
        return TrainingSettings()
    stored = dict(row.default_config or {})
    config = dict(stored.pop("config", {}))
    method, size = config.pop("method", None), config.pop(ENSEMBLE_SIZE, 1)
    defaults = TrainingRunCreate(method=method, config=config, ensemble_size=size, **stored)
    return TrainingSettings(
        train_every=row.train_every,
        auto_promote=row.auto_promote,
        defaults=defaults,
        sampler=row.sampler,
        refill_pairs=row.refill_pairs,
    )


def write_settings(
    session: Session, project_id: uuid.UUID, body: TrainingSettings, caller: Annotator
) -> TrainingSettings:
    """Replace the project's training settings."""
    project = get_project(session, project_id, caller)
    request = checked_request(body.defaults)  # stored as runs store it: method in config
    row = repo.training_settings(session, project.id)
    if row is None:
        row = ProjectTraining(project_id=project.id)
        session.add(row)
    row.train_every, row.auto_promote = body.train_every, body.auto_promote
    row.sampler, row.refill_pairs = body.sampler, body.refill_pairs
    row.default_config = request
    session.flush()
    return body
