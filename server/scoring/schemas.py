"""Request and response bodies of the scoring endpoint and its API keys."""

from __future__ import annotations

import uuid
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.fields import Text


class ScoredTrajectory(BaseModel):
    """One trajectory's arrays: ``obs`` (T, *observation_shape), ``actions`` (T, A)."""

    model_config = ConfigDict(extra="forbid")

    obs: list[Any]
    actions: list[Any]
    rationale: str | None = Field(default=None, max_length=2000)


class ScoreRequest(BaseModel):
    """One trajectory (``obs``/``actions``) or a batch (``trajectories``)."""

    model_config = ConfigDict(extra="forbid")

    obs: list[Any] | None = None
    actions: list[Any] | None = None
    trajectories: list[ScoredTrajectory] | None = Field(default=None, max_length=4096)
    rationale: str | None = Field(
        default=None, max_length=2000, description="decompose every return along this reason"
    )
    task_text: str | None = Field(
        default=None, max_length=2000, description="defaults to the project's task text"
    )


class TrajectoryScore(BaseModel):
    """Scores of one trajectory; the decomposition only when a rationale was given, the
    ensemble's spread only when ``ensemble_std`` was asked for."""

    step_rewards: list[float]
    total: float = Field(description="the segment return: the sum of the step rewards")
    aligned: float | None = None
    orthogonal: float | None = None
    step_aligned: list[float] | None = None
    step_std: list[float] | None = Field(
        default=None,
        description="per step, the standard deviation of r_t over the ensemble members",
    )
    total_std: float | None = Field(
        default=None,
        description="the standard deviation over the members of their segment returns",
    )


class ScoreResponse(BaseModel):
    """Scores in request order, and the model version that produced them."""

    model_version: int
    model_id: uuid.UUID
    items: list[TrajectoryScore]
    ensemble_size: int | None = Field(
        default=None, description="the members behind step_std/total_std, when asked for"
    )


class ScoringKeyCreate(BaseModel):
    """A new API key's label."""

    model_config = ConfigDict(extra="forbid")

    name: Text = Field(min_length=1, max_length=200)


class ScoringKeyCreated(BaseModel):
    """A new API key; ``key`` is shown only now (it is stored hashed)."""

    id: uuid.UUID
    project_id: uuid.UUID
    name: str
    key: str
