"""Making pairs, serving the next query, recording and revising answers (the caller commits)."""

from __future__ import annotations

import random
import re
import uuid
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from server.annotation import queries
from server.annotation import repository as repo
from server.annotation.samplers import PairProposal, PoolScorer, SegmentRef
from server.annotation.schemas import (
    AnnotationCreate,
    AnnotationUpdate,
    PairsCreate,
    QueryRead,
    SegmentRead,
)
from server.db.models import (
    Annotation,
    AnnotationRevision,
    Annotator,
    PresentedOrder,
    Project,
    Query,
    Segment,
)
from server.errors import Conflict, InvalidInput, NotFound
from server.quality.checks import serve_check
from server.quality.schemas import QualitySettings

LOCK_BATCH = 5
PAIR_CHUNK = 500  # pairs per write transaction of a large pair creation
ANALYZE_AFTER_PAIRS = 1000  # a creation this large refreshes the planner statistics (PostgreSQL)
UnitsOfWork = Callable[[], AbstractContextManager[Session]]


class Unread:
    """The type of :data:`UNREAD`."""


UNREAD = Unread()
"""Not read yet (:func:`next_query`'s ``outstanding``), where None means "none"."""


def propose_pairs(
    session: Session, project: Project, body: PairsCreate, scorer: PoolScorer | None = None
) -> list[PairProposal]:
    """Up to ``n_pairs`` pairs from the project's renderable trajectories (reads only).

    ``scorer`` scores pools for an active sampler (the active model's ensemble); without one
    an active sampler draws uniformly.
    """
    rng = np.random.default_rng(body.seed)
    try:
        proposals = queries.propose(session, project, body.sampler, body.n_pairs, rng, scorer)
    except ValueError as exc:
        raise InvalidInput("sampler", str(exc).removeprefix("sampler: ")) from exc
    if not proposals and not queries.candidates_of(session, project.id):
        raise Conflict("project_id: the project has no trajectories with video to pair yet")
    return proposals


def store_pairs(
    session: Session, project_id: uuid.UUID, body: PairsCreate, proposals: Sequence[PairProposal]
) -> list[QueryRead]:
    """Insert the proposals' new segments and their queries, a statement each."""
    rows, ids = queries.insert_queries(
        session,
        project_id,
        proposals,
        sampler=body.sampler,
        priority=body.priority,
        required_annotations=body.required_annotations,
    )
    return [_read(row, p, ids) for row, p in zip(rows, proposals, strict=True)]


def create_pairs(
    units: UnitsOfWork, project: Project, body: PairsCreate, proposals: Sequence[PairProposal]
) -> list[QueryRead]:
    """Store the proposals in transactions of ``PAIR_CHUNK`` pairs each.

    Between chunks SQLite's write lock is free, so annotators wait for one chunk (tens of ms),
    never for the whole batch. A failure keeps the chunks committed before it: whole pairs,
    each servable on its own.
    """
    created: list[QueryRead] = []
    for start in range(0, len(proposals), PAIR_CHUNK):
        with units() as session:
            created += store_pairs(session, project.id, body, proposals[start : start + PAIR_CHUNK])
            last = start + PAIR_CHUNK >= len(proposals)
            if last and len(proposals) >= ANALYZE_AFTER_PAIRS:
                repo.refresh_statistics(session)  # with the last chunk: no extra transaction
    return created


def make_pairs(session: Session, project: Project, body: PairsCreate) -> list[QueryRead]:
    """Propose and store pairs in the caller's transaction (seeding, demos, benchmarks)."""
    created = store_pairs(session, project.id, body, propose_pairs(session, project, body))
    if len(created) >= ANALYZE_AFTER_PAIRS:
        repo.refresh_statistics(session)
    return created


def _read(row: dict[str, Any], p: PairProposal, ids: dict[repo.SegmentKey, uuid.UUID]) -> QueryRead:
    # Built from values just written: construction without re-validation (10k pairs: 1 s less).
    def segment(ref: SegmentRef) -> SegmentRead:
        return SegmentRead.model_construct(
            id=ids[queries.segment_key(ref)],
            trajectory_id=ref.trajectory_id,
            start=ref.start,
            end=ref.end,
        )

    return QueryRead.model_construct(
        id=row["id"],
        segment_a=segment(p.a),
        segment_b=segment(p.b),
        sampler=row["sampler"],
        acquisition_score=p.score,
        priority=row["priority"],
        required_annotations=row["required_annotations"],
    )


def next_query(
    session: Session,
    project: Project,
    annotator: Annotator,
    exclude: list[uuid.UUID],
    now: datetime,
    lease: timedelta,
    rng: random.Random,
    quality: QualitySettings | None = None,
    outstanding: Annotation | Unread | None = UNREAD,
) -> Annotation | None:
    """The annotator's next assignment: an outstanding one, a quality check (at the
    project's ``quality`` settings, read when not given), or a new lease.

    ``outstanding``: the annotator's outstanding assignment not in ``exclude``, where the
    caller read it already (:func:`server.quality.repository.lease_start`); :data:`UNREAD`
    reads it here.

    A new lease randomises which segment is shown on the left and records it. The quota is
    re-counted after the row lock is taken, because the candidate scan may have read before a
    concurrent lease committed.
    """
    held = (
        repo.outstanding_assignment(session, annotator.id, now, exclude)
        if isinstance(outstanding, Unread)
        else outstanding
    )
    if held is not None:
        return held
    check = serve_check(session, project, annotator, now, lease, rng, quality)
    if check is not None:
        return check
    # SQLite runs one write transaction at a time, and this one began before the scan: its
    # first candidate still has room when it is leased, so one is read and not re-checked.
    serialised = session.get_bind().dialect.name == "sqlite"
    tried: list[uuid.UUID] = list(exclude)
    while True:
        args = (session, project.id, annotator.id, now, tried)
        # Skipping locked rows keeps concurrent annotators apart; when every candidate is
        # locked, wait for one instead of wrongly answering "nothing left".
        candidates = repo.lock_candidates(
            *args, 1 if serialised else LOCK_BATCH
        ) or repo.lock_candidates(*args, 1, skip_locked=False)
        if not candidates:
            return None
        for query in candidates:
            tried.append(query.id)
            assignment = _lease(session, query, annotator, now, lease, rng, not serialised)
            if assignment is not None:
                return assignment


def _lease(
    session: Session,
    query: Query,
    annotator: Annotator,
    now: datetime,
    lease: timedelta,
    rng: random.Random,
    if_room: bool,
) -> Annotation | None:
    """A new assignment with a coin-flip for which segment is shown on the left.

    Inserted with one Core statement (:func:`repo.insert_assignment`), then attached to the
    session as the row it wrote: the ORM's flush of one new object cost several times the
    INSERT. With ``if_room`` the statement re-checks, under the row lock, that the query still
    needs this annotator (None when it does not), in the same round trip as the insert.
    """
    order = PresentedOrder.AB if rng.random() < 0.5 else PresentedOrder.BA
    assignment = repo.insert_assignment(
        session,
        if_room=if_room,
        query_id=query.id,
        annotator_id=annotator.id,
        presented_order=order,
        shown_at=now,
        lease_until=now + lease,
    )
    if assignment is None:
        return None
    # Held, so the session's weak identity map keeps it loaded (no history: nothing to flush).
    set_committed_value(assignment, "query", query)
    asks = int(query.required_annotations > 0)  # a candidate has room, so it does
    repo.count_annotator(session, query.project_id, annotator.id, served=asks)
    return assignment


def shown_segments(session: Session, assignment: Annotation) -> tuple[Query, Segment, Segment]:
    """The query and its (left, right) segments in the order this annotator sees them."""
    query = repo.query_by_id(session, assignment.query_id)
    segments = repo.segments_by_id(session, [query.segment_a_id, query.segment_b_id])
    return query, *shown_order(assignment, query, segments)


def shown_order(
    assignment: Annotation, query: Query, segments: dict[uuid.UUID, Segment]
) -> tuple[Segment, Segment]:
    """The query's (left, right) segments, of ``segments`` by id, as this annotator sees them."""
    seg_a, seg_b = segments[query.segment_a_id], segments[query.segment_b_id]
    if assignment.presented_order is PresentedOrder.AB:
        return seg_a, seg_b
    return seg_b, seg_a


def submit_annotation(
    session: Session,
    annotator: Annotator,
    query_id: uuid.UUID,
    body: AnnotationCreate,
    now: datetime,
    served: tuple[Annotation, uuid.UUID] | Unread | None = UNREAD,
) -> tuple[Annotation, bool]:
    """Record the answer; returns (assignment, created). A repeat with the same key replays.

    ``served``: :func:`repo.assignment_in_project`, where the caller read it already
    (:func:`repo.caller_and_assignment`); :data:`UNREAD` reads it here."""
    found = (
        repo.assignment_in_project(session, query_id, annotator.id)
        if isinstance(served, Unread)
        else served
    )
    if found is None:
        raise NotFound(f"query_id: query {query_id} was not served to you")
    assignment, project_id = found
    key = body.idempotency_key
    rationale = normalise_rationale(body.rationale)
    if key is not None and repo.key_used_elsewhere(session, annotator.id, key, query_id):
        raise Conflict("idempotency_key: already used for another query")
    values: dict[str, object] = {
        "choice": body.choice,
        "rationale": rationale,
        "replays": body.replays,
        "answered_at": now,
        "idempotency_key": key,
        "shown_at": assignment.shown_at,
    }
    if body.seconds_on_screen is not None:
        # A preloaded pair is leased before it is shown; the page reports when it really was.
        shown = now - timedelta(seconds=body.seconds_on_screen)
        values["shown_at"] = max(assignment.shown_at, shown)
    # The answer, the rationale's use and the counts; the assignment then holds the answer.
    term = rationale[:500]
    if repo.complete_assignment(session, assignment, project_id, values, term, now) is not None:
        return assignment, True
    session.refresh(assignment)
    same = assignment.choice == body.choice and assignment.rationale == rationale
    if key is not None and assignment.idempotency_key == key and same:
        return assignment, False
    raise Conflict(f"query_id: you already answered query {query_id}")


def revise_annotation(
    session: Session,
    annotator: Annotator,
    query_id: uuid.UUID,
    body: AnnotationUpdate,
    now: datetime,
) -> Annotation:
    """Change an answer, keeping the one it replaces as a revision (a no-op when unchanged).

    Allowed while the query's lease lasts, and always for the annotator's last answer.
    """
    assignment = repo.assignment(session, query_id, annotator.id)
    if assignment is None:
        raise NotFound(f"query_id: query {query_id} was not served to you")
    if assignment.choice is None or assignment.answered_at is None:
        raise Conflict(f"query_id: query {query_id} is not answered yet (POST the answer first)")
    rationale = normalise_rationale(body.rationale)
    if assignment.choice == body.choice and assignment.rationale == rationale:
        return assignment
    project_id = session.get_one(Query, query_id).project_id
    last = repo.last_answer_id(session, project_id, annotator.id)
    if assignment.lease_until <= now and last != assignment.id:
        raise Conflict("query_id: its lease has ended and it is not your last answer")
    session.add(
        AnnotationRevision(
            annotation_id=assignment.id,
            choice=assignment.choice,
            rationale=assignment.rationale,
            answered_at=assignment.answered_at,
            revised_at=now,
        )
    )
    if assignment.rationale != rationale:
        _recount_rationale(session, project_id, assignment.rationale, rationale, now)
    assignment.choice, assignment.rationale, assignment.answered_at = body.choice, rationale, now
    session.flush()
    return assignment


def _recount_rationale(
    session: Session, project_id: uuid.UUID, old: str, new: str, now: datetime
) -> None:
    """Move one use from the replaced rationale to the new one (the chips stay honest)."""
    if old:
        repo.forget_rationale_use(session, project_id, old[:500])
    if new:
        repo.upsert_rationale(session, project_id, new[:500], now)


_SPACES = re.compile(r"\s+")


def normalise_rationale(text: str) -> str:
    """Trim and collapse whitespace, so the vocabulary does not fill with near-duplicates."""
    return _SPACES.sub(" ", text).strip()
