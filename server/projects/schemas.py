"""Request and response bodies for projects, annotators and sign-in."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.annotation.schemas import ShownSide
from server.db.models import ObservationKind, Role
from server.fields import JSON_INTEGER, Integer, Text

DEFAULT_PROMPT = "Why is the one you chose better?"
GUIDELINES_MAX = 20_000
GUIDELINES_HELP = "Markdown shown to annotators on their first visit and behind the ? key"


class ProjectCreate(BaseModel):
    """A new project's task and spec."""

    model_config = ConfigDict(extra="forbid")

    name: Text = Field(min_length=1, max_length=200)
    task_text: Text = Field(min_length=1, max_length=2000)
    rationale_prompt: Text = Field(default=DEFAULT_PROMPT, min_length=1, max_length=500)
    observation_kind: ObservationKind = ObservationKind.STATE
    observation_shape: list[Annotated[int, Field(ge=1, le=4096), JSON_INTEGER]] = Field(
        min_length=1, max_length=3
    )
    action_dim: Integer = Field(ge=1, le=1024)
    segment_length: Integer = Field(ge=1, le=1000)
    simulator: str | None = Field(
        default=None,
        pattern=r"^[a-z0-9_]+:[A-Za-z0-9_.\-]+$",
        description=(
            "re-renders uploaded states: metaworld:<task> (push, push-wall, ...) or"
            " maniskill:<env id> (MS-Pick-Larger-v1, ...)"
        ),
    )

    guidelines: Text = Field(default="", max_length=GUIDELINES_MAX, description=GUIDELINES_HELP)
    render_size: int = Field(
        default=256,
        ge=64,
        le=1024,
        description=(
            "side in pixels of the videos: simulator re-renders are drawn at it, smaller"
            " uploaded frames are enlarged to it by a whole factor (nearest neighbour)"
        ),
    )

    @model_validator(mode="after")
    def _check_shape(self) -> ProjectCreate:
        if any(d < 1 or d > 4096 for d in self.observation_shape):
            raise ValueError("observation_shape: every dimension must be in 1..4096")
        is_image = self.observation_kind is ObservationKind.IMAGE
        if is_image and (len(self.observation_shape) != 3 or self.observation_shape[2] != 3):
            raise ValueError("observation_shape: image observations must be [H, W, 3]")
        if self.simulator is not None:
            _check_simulator(self.simulator)
        return self


def _check_simulator(simulator: str) -> None:
    """Only simulators the render job can re-render are accepted."""
    from recouple_core.simulators.registry import check_simulator

    try:
        check_simulator(simulator)
    except ValueError as exc:
        raise ValueError(f"simulator: {exc}") from None


class ProjectUpdate(BaseModel):
    """Changes to a project (admin): its guidelines."""

    model_config = ConfigDict(extra="forbid")

    guidelines: Text = Field(max_length=GUIDELINES_MAX, description=GUIDELINES_HELP)


class ProjectRead(BaseModel):
    """A project as stored."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    name: str
    task_text: str
    rationale_prompt: str
    observation_kind: ObservationKind
    observation_shape: list[int]
    action_dim: int
    segment_length: int
    simulator: str | None
    guidelines: str
    render_size: int
    created_at: datetime


class ProjectList(BaseModel):
    """Projects visible to the caller."""

    items: list[ProjectRead]
    total: int


class AnnotatorCreate(BaseModel):
    """A new annotator of a project."""

    model_config = ConfigDict(extra="forbid")

    name: Text = Field(min_length=1, max_length=200)


class AnnotatorRead(BaseModel):
    """A token holder (never the token)."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    name: str
    role: Role
    project_id: uuid.UUID | None
    created_at: datetime


class AnnotatorCreated(AnnotatorRead):
    """A new annotator with the token, shown this once."""

    token: str


class AnnotatorList(BaseModel):
    """A project's annotators."""

    items: list[AnnotatorRead]
    total: int


class SignIn(BaseModel):
    """An annotator's token."""

    model_config = ConfigDict(extra="forbid")

    token: Text = Field(min_length=1, max_length=200)


ExampleAnswer = Literal["a", "b", "equal", "both_bad"]
MAX_EXAMPLES = 6


class ExampleCreate(BaseModel):
    """One example pair: a query of the project, its intended answer (A/B terms) and reason."""

    model_config = ConfigDict(extra="forbid")

    query_id: uuid.UUID
    answer: ExampleAnswer = Field(description="a, b, equal or both_bad; A is shown on the left")
    rationale: Text = Field(min_length=1, max_length=500)


class ExamplesUpdate(BaseModel):
    """The guidelines' example pairs, in order (replaces the earlier list; [] removes them)."""

    model_config = ConfigDict(extra="forbid")

    items: list[ExampleCreate] = Field(max_length=MAX_EXAMPLES)


class ExampleRead(BaseModel):
    """An example pair as the guidelines show it: A on the left, B on the right."""

    query_id: uuid.UUID
    answer: ExampleAnswer
    rationale: str
    fps: int
    left: ShownSide
    right: ShownSide


class ExampleList(BaseModel):
    """The project's example pairs, in order."""

    items: list[ExampleRead]
    total: int
