"""Request and response bodies for trajectories."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from server.db.models import RenderStatus
from server.fields import JsonObject, Text

Source = Annotated[Text, Field(min_length=1, max_length=500)]


class TrajectoryIn(BaseModel):
    """One rollout as nested lists; shapes are checked against the project afterwards."""

    model_config = ConfigDict(extra="forbid")

    obs: list[Any] = Field(min_length=1)
    actions: list[Any] = Field(min_length=1)
    states: list[Any] | None = None
    frames: list[Any] | None = None
    source: Source = "upload"
    meta: JsonObject = Field(default_factory=dict)


class TrajectoryUpload(BaseModel):
    """A JSON upload of one or more trajectories."""

    model_config = ConfigDict(extra="forbid")

    trajectories: list[TrajectoryIn] = Field(min_length=1, max_length=1000)


class TrajectoryRead(BaseModel):
    """A stored trajectory (without its arrays)."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    project_id: uuid.UUID
    content_hash: str
    source: str
    length: int
    has_states: bool
    render_status: RenderStatus
    render_error: str | None
    meta: dict[str, Any]
    created_at: datetime


class TrajectoryList(BaseModel):
    """Trajectories of a project."""

    items: list[TrajectoryRead]
    total: int


class UploadResult(BaseModel):
    """What an upload stored: new rows, and ids of identical trajectories already present."""

    created: list[TrajectoryRead]
    duplicates: list[uuid.UUID]
