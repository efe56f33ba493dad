"""Request and response bodies for pairs, serving and answers."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from server.annotation.samplers import SAMPLER_NAMES
from server.db.models import Choice, PresentedOrder
from server.fields import JSON_INTEGER, Integer, Number, Text

SAMPLER_PATTERN = "^(" + "|".join(SAMPLER_NAMES) + ")$"


class PairsCreate(BaseModel):
    """Make ``n_pairs`` new queries with a sampler."""

    model_config = ConfigDict(extra="forbid")

    n_pairs: Integer = Field(ge=1, le=10_000)
    sampler: str = Field(default="uniform", pattern=SAMPLER_PATTERN)
    required_annotations: Integer = Field(default=1, ge=1, le=100)
    priority: Integer = Field(default=0, ge=-1000, le=1000)
    seed: Annotated[int, Field(ge=0, le=2**63 - 1), JSON_INTEGER] | None = None


class SegmentRead(BaseModel):
    """A trajectory's step range."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    trajectory_id: uuid.UUID
    start: int
    end: int


class QueryRead(BaseModel):
    """A stored query (admin view: which segment is A and which is B)."""

    id: uuid.UUID
    segment_a: SegmentRead
    segment_b: SegmentRead
    sampler: str
    acquisition_score: float | None
    priority: int
    required_annotations: int


class PairsCreated(BaseModel):
    """The new queries."""

    items: list[QueryRead]
    total: int


class NextQueryRequest(BaseModel):
    """Ask for a query; ``exclude`` lists ids the page already holds (current, preloaded)."""

    model_config = ConfigDict(extra="forbid")

    exclude: list[uuid.UUID] = Field(default_factory=list, max_length=20)


class ShownSide(BaseModel):
    """What one side of the screen plays: a time window of a trajectory's video."""

    video_url: str
    start_time: float
    end_time: float
    steps: int


class ServedQuery(BaseModel):
    """A query as the annotator sees it: sides only, never which one is A."""

    query_id: uuid.UUID
    task_text: str
    rationale_prompt: str
    fps: int
    left: ShownSide
    right: ShownSide
    lease_until: datetime


class Progress(BaseModel):
    """How far the annotator is."""

    answered: int
    open: int


class NextQuery(BaseModel):
    """The next query, or none (with the reason) when nothing is open."""

    query: ServedQuery | None
    progress: Progress
    reason: str | None = None


class AnnotationCreate(BaseModel):
    """An answer to a served query."""

    model_config = ConfigDict(extra="forbid")

    choice: Choice
    rationale: Text = Field(default="", max_length=2000)
    replays: Integer = Field(default=0, ge=0, le=100_000)
    idempotency_key: Text | None = Field(default=None, min_length=1, max_length=100)
    seconds_on_screen: Number | None = Field(
        default=None, ge=0, le=86_400, description="time since the page showed the pair"
    )


class AnnotationUpdate(BaseModel):
    """A changed answer to a query the caller already answered."""

    model_config = ConfigDict(extra="forbid")

    choice: Choice
    rationale: Text = Field(default="", max_length=2000)


class AnnotationRead(BaseModel):
    """A recorded answer."""

    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    query_id: uuid.UUID
    choice: Choice | None
    rationale: str
    presented_order: PresentedOrder
    shown_at: datetime
    answered_at: datetime | None
    replays: int
    idempotency_key: str | None


class RecentAnswer(BaseModel):
    """One of the caller's answers that can still be changed, with the pair as it was shown."""

    query: ServedQuery
    choice: Choice
    rationale: str
    answered_at: datetime
    revisable_until: datetime | None = Field(
        description="when its lease ends; null for the last answer past its lease (it stays"
        " revisable until the next answer)"
    )


class RecentAnswers(BaseModel):
    """The caller's revisable answers in a project, newest first."""

    items: list[RecentAnswer]


class RationaleSuggestion(BaseModel):
    """An earlier rationale and how often it was used."""

    text: str
    uses: int


class RationaleList(BaseModel):
    """Autocomplete suggestions."""

    items: list[RationaleSuggestion]
