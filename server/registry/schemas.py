"""Response bodies of the model registry."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict


class ModelVersionRead(BaseModel):
    """A registered model: metrics, config and the labels it was trained on."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    project_id: uuid.UUID
    run_id: uuid.UUID
    version: int
    method: str
    encoder: str
    checkpoint: str
    holdout_accuracy: float | None
    metrics: dict[str, Any]
    config: dict[str, Any]
    label_snapshot: dict[str, Any]
    created_at: datetime
    active: bool = False


class ModelVersionList(BaseModel):
    """A project's versions, newest first, and the active version's number."""

    items: list[ModelVersionRead]
    total: int
    active_version: int | None
