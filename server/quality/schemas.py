"""Request and response bodies for the quality report, its settings and gold pairs."""

from __future__ import annotations

import enum
import uuid
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.db.quality_models import DEFAULT_CHECK_RATE, GoldSource


class FlagKind(enum.StrEnum):
    """A problem the report can find with an annotator."""

    LOW_AGREEMENT = "low_agreement"
    SIDE_BIAS = "side_bias"
    FAST = "fast"
    NOT_WATCHED = "not_watched"
    EMPTY_RATIONALES = "empty_rationales"
    INCONSISTENT = "inconsistent"
    GOLD_ERRORS = "gold_errors"


class QualityFlag(BaseModel):
    """One problem and why it was raised (the numbers behind it)."""

    kind: FlagKind
    reason: str


class Tally(BaseModel):
    """``hits`` of ``n`` (agreements, correct gold answers, consistent repeats)."""

    hits: int
    n: int
    rate: float | None
    p_value: float | None = Field(description="one-sided binomial test against the reference")


class SideBias(BaseModel):
    """Screen-side choices and the two-sided binomial test of left against 1/2."""

    left: int
    right: int
    p_value: float | None


class Timing(BaseModel):
    """Seconds per answer; outliers by a robust z-score of log seconds over the project."""

    median_seconds: float | None
    fast_outliers: int
    slow_outliers: int
    not_watched: int = Field(description="answers given faster than the clip plays")


class AnnotatorQuality(BaseModel):
    """One annotator's measures and the flags they raise."""

    annotator_id: uuid.UUID
    name: str
    answers: int
    labels: int = Field(description="answers with a preference (left, right or equal)")
    agreement: Tally
    agreement_reference: float | None = Field(
        description="the others' agreement rate among themselves (the test's reference)"
    )
    side: SideBias
    timing: Timing
    empty_rationale_share: float | None
    self_agreement: Tally
    gold_accuracy: Tally
    flags: list[QualityFlag]


class QualityReport(BaseModel):
    """The project's agreement and every annotator's quality (labels oriented A/B)."""

    project_id: uuid.UUID
    alpha: float | None = Field(
        description="Krippendorff's alpha (nominal) over pairs with two or more labels"
    )
    units: int = Field(description="pairs with two or more labels")
    annotators: list[AnnotatorQuality]


class QualitySettings(BaseModel):
    """How often checks are served and whether flagged annotators' labels are left out."""

    model_config = ConfigDict(extra="forbid")

    gold_rate: float = Field(default=DEFAULT_CHECK_RATE, ge=0, le=1)
    repeat_rate: float = Field(default=DEFAULT_CHECK_RATE, ge=0, le=1)
    exclude_flagged: bool = Field(
        default=False, description="leave flagged annotators' labels out of training and exports"
    )

    @model_validator(mode="after")
    def _check_sum(self) -> QualitySettings:
        if self.gold_rate + self.repeat_rate > 1:
            raise ValueError("repeat_rate: gold_rate + repeat_rate must be at most 1")
        return self


GoldAnswer = Literal["a", "b", "equal"]
GOLD_LABELS: dict[str, float] = {"a": 1.0, "b": 0.0, "equal": 0.5}
GOLD_ANSWERS: dict[float, GoldAnswer] = {1.0: "a", 0.0: "b", 0.5: "equal"}


class GoldPairCreate(BaseModel):
    """Mark one of the project's queries with its known answer (A better, B better, equal)."""

    model_config = ConfigDict(extra="forbid")

    query_id: uuid.UUID
    answer: GoldAnswer


class GoldGenerate(BaseModel):
    """Generate gold pairs from the trajectories' per-step rewards (``meta.rewards``)."""

    model_config = ConfigDict(extra="forbid")

    n_pairs: int = Field(ge=1, le=1000)
    seed: int | None = Field(default=None, ge=0)


class GoldPairRead(BaseModel):
    """A gold pair."""

    query_id: uuid.UUID
    answer: GoldAnswer
    source: GoldSource


class GoldPairList(BaseModel):
    """The project's gold pairs."""

    items: list[GoldPairRead]
    total: int
