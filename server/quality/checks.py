"""Quality checks in the queue: settings, gold pairs, and serving gold pairs and repeats.

Before a new lease, the annotator gets a gold pair with probability ``gold_rate`` and a repeat
of an earlier answer with probability ``repeat_rate`` (when one is available). The coin is
drawn first and only the pool it lands on is read, so most leases read neither; a project
whose rates are both 0 draws no coin and serves exactly as before.
A check is an ordinary assignment of an ordinary query: the served body cannot tell it apart.
"""

from __future__ import annotations

import random
import uuid
from datetime import datetime, timedelta

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.annotation.repository import set_required_annotations
from server.db.models import Annotation, Annotator, PresentedOrder, Project, Query
from server.db.quality_models import GoldPair, GoldSource, ProjectQuality, RepeatCheck
from server.errors import InvalidInput
from server.projects.examples import is_example
from server.projects.service import visible_project
from server.quality import repository as repo
from server.quality.schemas import (
    GOLD_ANSWERS,
    GOLD_LABELS,
    GoldPairCreate,
    GoldPairRead,
    QualitySettings,
)

REPEAT_GAP = 5
"""A repeat serves one of the annotator's answers older than its last ``REPEAT_GAP``."""


def read_settings(session: Session, project_id: uuid.UUID) -> QualitySettings:
    """The project's quality settings (the defaults when never set)."""
    row = repo.quality_settings(session, project_id)
    stored = None if row is None else (row.gold_rate, row.repeat_rate, row.exclude_flagged)
    return _settings(stored)


def project_for_lease(
    start: repo.LeaseStart, project_id: uuid.UUID, caller: Annotator
) -> tuple[Project, QualitySettings]:
    """The project (404 as :func:`~server.projects.service.get_project`) and its quality
    settings, from the lease's first read (:func:`repo.lease_start`), for :func:`serve_check`."""
    return visible_project(start.project, project_id, caller), _settings(start.quality)


def _settings(stored: repo.StoredQuality | None) -> QualitySettings:
    """Stored (gold rate, repeat rate, exclude flagged) as settings; the defaults for None."""
    if stored is None:
        return QualitySettings()
    gold_rate, repeat_rate, exclude_flagged = stored
    return QualitySettings(
        gold_rate=gold_rate, repeat_rate=repeat_rate, exclude_flagged=exclude_flagged
    )


def write_settings(session: Session, project_id: uuid.UUID, body: QualitySettings) -> None:
    """Replace the project's quality settings."""
    row = repo.quality_settings(session, project_id)
    if row is None:
        row = ProjectQuality(project_id=project_id)
        session.add(row)
    row.gold_rate, row.repeat_rate = body.gold_rate, body.repeat_rate
    row.exclude_flagged = body.exclude_flagged
    session.flush()


def mark_gold(session: Session, project: Project, body: GoldPairCreate) -> GoldPair:
    """Record a query's known answer; it leaves the regular queue and becomes a check."""
    query = repo.project_query(session, project.id, body.query_id)
    if query is None:
        raise InvalidInput("query_id", f"no query {body.query_id} in this project")
    if is_example(session, query):
        raise InvalidInput("query_id", "an example of the guidelines cannot be a gold pair")
    gold = session.get(GoldPair, query.id)
    if gold is None:
        gold = GoldPair(query_id=query.id)
        session.add(gold)
    gold.label, gold.source = GOLD_LABELS[body.answer], GoldSource.ADMIN
    set_required_annotations(session, query, 0)
    session.flush()
    return gold


def gold_read(gold: GoldPair) -> GoldPairRead:
    """The API view of a gold pair."""
    return GoldPairRead(query_id=gold.query_id, answer=GOLD_ANSWERS[gold.label], source=gold.source)


def serve_check(
    session: Session,
    project: Project,
    annotator: Annotator,
    now: datetime,
    lease: timedelta,
    rng: random.Random,
    config: QualitySettings | None = None,
) -> Annotation | None:
    """A gold pair or a repeat at the project's rates (``config``, read when not given), or
    None for a regular query."""
    if config is None:
        config = read_settings(session, project.id)
    if not config.gold_rate and not config.repeat_rate:
        return None
    # The coin first, then only the pool it landed on is read: most leases read neither.
    # Each check is still served with its rate's probability whenever its pool has one.
    draw = rng.random()
    if draw < config.gold_rate:
        gold = repo.unserved_gold(session, project.id, annotator.id)
        if not gold:
            return None
        query = session.get_one(Query, gold[rng.randrange(len(gold))])
        order = PresentedOrder.AB if rng.random() < 0.5 else PresentedOrder.BA
        return _assign(session, query, annotator, order, now, lease)
    if draw < config.gold_rate + config.repeat_rate:
        repeatable = repo.repeatable_answers(session, project.id, annotator.id, REPEAT_GAP)
        if not repeatable:
            return None
        original = session.get_one(Annotation, repeatable[rng.randrange(len(repeatable))])
        return _repeat(session, original, annotator, now, lease)
    return None


def _repeat(
    session: Session, original: Annotation, annotator: Annotator, now: datetime, lease: timedelta
) -> Annotation | None:
    """A new query on the original's segments, served with the sides swapped.

    The query, its check and its lease are written in one flush (one savepoint): the ids are
    set here, so nothing waits for another's INSERT.
    """
    first = session.get_one(Query, original.query_id)
    query = Query(
        id=uuid.uuid4(),
        project_id=first.project_id,
        segment_a_id=first.segment_a_id,
        segment_b_id=first.segment_b_id,
        sampler=first.sampler,
        acquisition_score=first.acquisition_score,
        priority=first.priority,
        required_annotations=0,
    )
    swapped = (
        PresentedOrder.BA if original.presented_order is PresentedOrder.AB else PresentedOrder.AB
    )
    check = RepeatCheck(query_id=query.id, original_id=original.id)
    assignment = _new_assignment(query, annotator, swapped, now, lease)
    try:
        with session.begin_nested():
            session.add_all([query, check, assignment])
            session.flush()
    except IntegrityError:  # a concurrent request repeated the same answer first
        return None
    return assignment


def _assign(
    session: Session,
    query: Query,
    annotator: Annotator,
    order: PresentedOrder,
    now: datetime,
    lease: timedelta,
) -> Annotation | None:
    """Lease the query to the annotator (None if a concurrent request already did)."""
    assignment = _new_assignment(query, annotator, order, now, lease)
    try:
        with session.begin_nested():
            session.add(assignment)
            session.flush()
    except IntegrityError:
        return None
    return assignment


def _new_assignment(
    query: Query, annotator: Annotator, order: PresentedOrder, now: datetime, lease: timedelta
) -> Annotation:
    return Annotation(
        query_id=query.id,
        annotator_id=annotator.id,
        presented_order=order,
        shown_at=now,
        lease_until=now + lease,
    )
