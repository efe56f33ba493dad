"""Project statistics: counts, labels per hour per annotator, tie rate and side bias."""

from __future__ import annotations

import statistics
import uuid
from collections import Counter, defaultdict
from collections.abc import Sequence
from datetime import datetime

from pydantic import BaseModel
from sqlalchemy.orm import Session

from server.annotation.repository import query_count
from server.db.models import Choice
from server.export.repository import assignment_rows
from server.trajectories.repository import status_counts

MIN_SPAN_SECONDS = 60.0


class AnnotatorStats(BaseModel):
    """One annotator's throughput and habits."""

    annotator_id: uuid.UUID
    name: str
    answered: int
    labels_per_hour: float | None
    median_seconds: float | None
    choices: dict[str, int]
    tie_rate: float | None
    left_rate: float | None


class ProjectStats(BaseModel):
    """Counts and rates for a project.

    ``labels_per_hour`` divides answers by the span from the first served to the last answered
    query (at least a minute); ``left_rate`` is left / (left + right), 0.5 meaning no side bias;
    ``tie_rate`` is equal / (left + right + equal).
    """

    trajectories: dict[str, int]
    queries: int
    leased: int
    answered: int
    choices: dict[str, int]
    tie_rate: float | None
    left_rate: float | None
    annotators: list[AnnotatorStats]


def _rates(choices: Counter[str]) -> tuple[float | None, float | None]:
    left, right, equal = choices["left"], choices["right"], choices["equal"]
    tie = equal / (left + right + equal) if left + right + equal else None
    side = left / (left + right) if left + right else None
    return tie, side


def _annotator_stats(
    annotator_id: uuid.UUID, name: str, rows: Sequence[tuple[Choice, datetime, datetime]]
) -> AnnotatorStats:
    choices = Counter(c.value for c, _, _ in rows)
    tie, side = _rates(choices)
    span = (max(a for _, _, a in rows) - min(s for _, s, _ in rows)).total_seconds()
    durations = [(a - s).total_seconds() for _, s, a in rows]
    return AnnotatorStats(
        annotator_id=annotator_id,
        name=name,
        answered=len(rows),
        labels_per_hour=len(rows) * 3600.0 / max(span, MIN_SPAN_SECONDS),
        median_seconds=statistics.median(durations),
        choices=dict(choices),
        tie_rate=tie,
        left_rate=side,
    )


def project_stats(session: Session, project_id: uuid.UUID, now: datetime) -> ProjectStats:
    """Statistics computed from the stored rows."""
    by_status = status_counts(session, project_id)
    n_queries = query_count(session, project_id)
    rows = assignment_rows(session, project_id)
    per_annotator: dict[tuple[uuid.UUID, str], list[tuple[Choice, datetime, datetime]]]
    per_annotator = defaultdict(list)
    leased = 0
    for r in rows:
        if r.choice is None or r.answered_at is None:
            leased += r.lease_until > now
            continue
        per_annotator[(r.annotator_id, r.name)].append((r.choice, r.shown_at, r.answered_at))
    choices = Counter(c.value for items in per_annotator.values() for c, _, _ in items)
    tie, side = _rates(choices)
    return ProjectStats(
        trajectories=by_status,
        queries=n_queries,
        leased=leased,
        answered=sum(choices.values()),
        choices=dict(choices),
        tie_rate=tie,
        left_rate=side,
        annotators=[_annotator_stats(k[0], k[1], v) for k, v in sorted(per_annotator.items())],
    )
