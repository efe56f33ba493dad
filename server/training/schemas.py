"""Request and response bodies of training runs and project training settings."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, StrictBool

from server.annotation.samplers import SAMPLER_NAMES
from server.annotation.schemas import SAMPLER_PATTERN
from server.db.training_models import (
    DEFAULT_ENCODER,
    DEFAULT_HOLDOUT_FRACTION,
    DEFAULT_MAX_ATTEMPTS,
    TrainingRunStatus,
    TrainingTrigger,
)
from server.fields import JSON_INTEGER, MAX_INT32, Integer, JsonObject, Number, Text


class TrainingRunCreate(BaseModel):
    """What to train: ``config`` holds ``recouple_core.config.TrainConfig`` fields."""

    model_config = ConfigDict(extra="forbid")

    method: Text | None = Field(
        default=None,
        description="bt-multi, recouple-ec, recouple-ic, ...; default: recouple-ec when the "
        "labels carry rationales, bt-multi otherwise",
    )
    config: JsonObject = Field(
        default_factory=dict, description="TrainConfig fields: max_updates, lr, seed, hidden, ..."
    )
    encoder: Text = Field(default=DEFAULT_ENCODER, min_length=1, max_length=500)
    ensemble_size: Integer = Field(
        default=1,
        ge=1,
        le=16,
        description="K > 1 also trains K bootstrap members, stored with the version: active "
        "samplers score pairs by their disagreement",
    )
    holdout_fraction: Number = Field(default=DEFAULT_HOLDOUT_FRACTION, ge=0.0, le=0.9)
    max_attempts: Integer = Field(default=DEFAULT_MAX_ATTEMPTS, ge=1, le=10)


class LabelSnapshotRead(BaseModel):
    """The labels a run used: how many, their hash, the training / held-out counts."""

    count: int
    hash: str
    n_train: int
    n_holdout: int
    holdout_fraction: float
    annotation_ids: list[str]
    holdout_ids: list[str]


class TrainingRunRead(BaseModel):
    """A run, its progress and outcome."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    project_id: uuid.UUID
    status: TrainingRunStatus
    trigger: TrainingTrigger
    trigger_label_count: int | None
    config: dict[str, Any]
    encoder: str
    holdout_fraction: float
    attempts: int
    max_attempts: int
    worker: str | None
    progress: dict[str, Any]
    label_snapshot: LabelSnapshotRead | None
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class TrainingRunList(BaseModel):
    """A project's runs, newest first."""

    items: list[TrainingRunRead]
    total: int


class TrainingSettings(BaseModel):
    """When a project trains by itself, and whether better models are promoted."""

    model_config = ConfigDict(extra="forbid", from_attributes=True)

    train_every: Annotated[int, Field(ge=1, le=MAX_INT32), JSON_INTEGER] | None = Field(
        default=None,
        description="start a run every N new labels (null: on demand only)",
    )
    auto_promote: StrictBool = True
    defaults: TrainingRunCreate = Field(
        default_factory=TrainingRunCreate, description="the request label-triggered runs use"
    )
    sampler: str = Field(
        default="uniform",
        pattern=SAMPLER_PATTERN,
        description="how the refill after each run chooses pairs: " + ", ".join(SAMPLER_NAMES),
    )
    refill_pairs: Integer = Field(
        default=0,
        ge=0,
        le=10_000,
        description="pairs the worker proposes after each successful run, from the version "
        "that run trained (promoted or not), above older pairs' priority (0: off)",
    )
