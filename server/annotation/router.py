"""Routes: make pairs, serve the next query, submit or revise an answer, progress, autocomplete."""

from __future__ import annotations

import random
import uuid
from datetime import datetime, timedelta

from fastapi import APIRouter, Query, Request, Response
from sqlalchemy.orm import Session

from recouple_core.encoders.language import load_language_encoder
from server.annotation import repository as repo
from server.annotation import service
from server.annotation.active import active_scorer
from server.annotation.samplers import ACTIVE_SAMPLERS
from server.annotation.schemas import (
    AnnotationCreate,
    AnnotationRead,
    AnnotationUpdate,
    NextQuery,
    NextQueryRequest,
    PairsCreate,
    PairsCreated,
    Progress,
    RationaleList,
    RationaleSuggestion,
    RecentAnswer,
    RecentAnswers,
    ServedQuery,
)
from server.config import Settings
from server.db.base import utcnow
from server.db.models import Annotation, Annotator, Project, Segment
from server.db.models import Query as QueryRow
from server.deps import (
    CallerIdDep,
    CurrentAnnotator,
    ReadingAdminDep,
    ReadSessionDep,
    RngDep,
    SessionDep,
    SettingsDep,
    UnitsOfWorkDep,
    as_caller,
)
from server.fields import NO_NUL
from server.projects.examples import shown_side
from server.projects.service import get_project
from server.quality.checks import project_for_lease
from server.quality.repository import LeaseStart, lease_start

router = APIRouter(tags=["annotation"])


@router.post("/projects/{project_id}/queries", response_model=PairsCreated, status_code=201)
def create_pairs(
    project_id: uuid.UUID,
    body: PairsCreate,
    session: ReadSessionDep,
    units: UnitsOfWorkDep,
    admin: ReadingAdminDep,
    settings: SettingsDep,
) -> Response:
    """Make new pairs to label with a sampler (admin), written in chunks of 500 pairs; active
    samplers score by the active model's ensemble."""
    project = get_project(session, project_id, admin)
    scorer = None
    if body.sampler in ACTIVE_SAMPLERS:
        scorer = active_scorer(session, project, settings.data_dir, load_language_encoder)
    proposals = service.propose_pairs(session, project, body, scorer)
    items = service.create_pairs(units, project, body, proposals)
    content = PairsCreated.model_construct(items=items, total=len(items)).model_dump_json()
    # Already built from the stored values: sent as is, not validated again against the model.
    return Response(content, status_code=201, media_type="application/json")


@router.post("/projects/{project_id}/queries/next", response_model=NextQuery)
async def next_query(
    project_id: uuid.UUID,
    body: NextQueryRequest,
    request: Request,
    caller_id: CallerIdDep,
    settings: SettingsDep,
    rng: RngDep,
) -> Response:
    """Lease the caller's next query, sides randomised; ``query`` is null when none is open."""
    work = lease_work(project_id, body, settings, rng)
    served = await as_caller(request, caller_id, work, durable=LEASE_IS_DURABLE)
    # Built and validated here: sent as is, not validated again against the response model.
    return _json(served.model_dump_json())


# A lease is not an answer: its commit need not survive a power cut (unit_of_work).
LEASE_IS_DURABLE = False


def lease_work(
    project_id: uuid.UUID, body: NextQueryRequest, settings: Settings, rng: random.Random
) -> LeaseWork:
    """What ``POST /projects/{id}/queries/next`` does in its unit of work (the route's and the
    fast path's, :mod:`server.annotation.fast_path`)."""
    return LeaseWork(project_id, body, settings, rng)


class LeaseWork:
    """A lease's unit of work: :meth:`prefetch` reads the caller, the project, its quality
    settings and the caller's outstanding assignment in one statement
    (:func:`server.quality.repository.lease_start`), before :func:`server.deps.run_as_caller`
    looks the caller up (then found in the session); the call does the rest."""

    def __init__(
        self, project_id: uuid.UUID, body: NextQueryRequest, settings: Settings, rng: random.Random
    ) -> None:
        self.project_id, self.body, self.settings, self.rng = project_id, body, settings, rng
        self._start: tuple[datetime, LeaseStart] | None = None

    def prefetch(self, session: Session, caller_id: uuid.UUID) -> None:
        """The lease's first read (the outstanding assignment too, unless some are excluded)."""
        now = utcnow()
        outstanding = not self.body.exclude
        start = lease_start(session, self.project_id, caller_id, now, outstanding=outstanding)
        self._start = now, start

    def __call__(self, session: Session, caller: Annotator) -> NextQuery:
        if self._start is None or self._start[1].caller is not caller:
            self.prefetch(session, caller.id)  # not prefetched in this session
        assert self._start is not None
        now, start = self._start
        project, quality = project_for_lease(start, self.project_id, caller)
        lease = timedelta(seconds=self.settings.lease_seconds)
        held = start.outstanding if start.read_outstanding else service.UNREAD
        assignment = service.next_query(
            session, project, caller, self.body.exclude, now, lease, self.rng, quality, held
        )
        if assignment is None:
            answered, open_ = repo.annotator_progress(session, project.id, caller.id, now)
            progress = Progress(answered=answered, open=open_)
            reason = (
                "no open queries" if open_ == 0 else "open queries are waiting for their videos"
            )
            return NextQuery(query=None, progress=progress, reason=reason)
        query = repo.query_by_id(session, assignment.query_id)
        (answered, open_), segments = repo.progress_and_segments(
            session, project.id, caller.id, now, (query.segment_a_id, query.segment_b_id)
        )
        shown = service.shown_order(assignment, query, segments)
        served = _served(project, assignment, query, shown, self.settings.video_fps)
        return NextQuery(query=served, progress=Progress(answered=answered, open=open_))


def _json(content: str, status_code: int = 200) -> Response:
    return Response(content, status_code=status_code, media_type="application/json")


def _served(
    project: Project,
    assignment: Annotation,
    query: QueryRow,
    shown: tuple[Segment, Segment],
    fps: int,
) -> ServedQuery:
    """The assignment's query as its annotator sees it (``shown``: its left and right sides)."""
    left, right = shown
    return ServedQuery(
        query_id=query.id,
        task_text=project.task_text,
        rationale_prompt=project.rationale_prompt,
        fps=fps,
        left=shown_side(left, fps),
        right=shown_side(right, fps),
        lease_until=assignment.lease_until,
    )


@router.get("/projects/{project_id}/annotations/recent", response_model=RecentAnswers)
def recent_answers(
    project_id: uuid.UUID,
    session: SessionDep,
    settings: SettingsDep,
    caller: CurrentAnnotator,
    limit: int = Query(default=10, ge=1, le=50),
) -> RecentAnswers:
    """The caller's answers that can still be changed (``PUT /queries/{id}/annotation``): those
    whose lease has not ended, and the last one; newest first, with the pair as it was shown."""
    project = get_project(session, project_id, caller)
    now, last = utcnow(), repo.last_answer_id(session, project.id, caller.id)
    items = []
    for a in repo.revisable_answers(session, project.id, caller.id, now, limit):
        assert a.choice is not None and a.answered_at is not None  # answered ones only
        until = a.lease_until if a.lease_until > now or a.id != last else None
        query, left, right = service.shown_segments(session, a)
        served = _served(project, a, query, (left, right), settings.video_fps)
        items.append(
            RecentAnswer(
                query=served,
                choice=a.choice,
                rationale=a.rationale,
                answered_at=a.answered_at,
                revisable_until=until,
            )
        )
    return RecentAnswers(items=items)


@router.get("/projects/{project_id}/progress", response_model=Progress)
def read_progress(project_id: uuid.UUID, session: SessionDep, caller: CurrentAnnotator) -> Progress:
    """How many queries the caller answered and how many are open to it (leases nothing)."""
    project = get_project(session, project_id, caller)
    answered, open_ = repo.annotator_progress(session, project.id, caller.id, utcnow())
    return Progress(answered=answered, open=open_)


@router.post(
    "/queries/{query_id}/annotation",
    response_model=AnnotationRead,
    status_code=201,
    responses={200: {"description": "an idempotent replay of an earlier submit"}},
)
async def create_annotation(
    query_id: uuid.UUID, body: AnnotationCreate, request: Request, caller_id: CallerIdDep
) -> Response:
    """Answer a query served to the caller; resending with the same key returns the answer."""
    answer, created = await as_caller(request, caller_id, answer_work(query_id, body))
    return _json(answer.model_dump_json(), 201 if created else 200)


def answer_work(query_id: uuid.UUID, body: AnnotationCreate) -> AnswerWork:
    """What ``POST /queries/{id}/annotation`` does in its (durable) unit of work: the answer
    and whether this request recorded it (the route's and the fast path's)."""
    return AnswerWork(query_id, body)


class AnswerWork:
    """An answer's unit of work: :meth:`prefetch` reads the caller and its assignment to the
    query in one statement (:func:`repo.caller_and_assignment`), as :class:`LeaseWork` does."""

    def __init__(self, query_id: uuid.UUID, body: AnnotationCreate) -> None:
        self.query_id, self.body = query_id, body
        self._read: tuple[Annotator | None, tuple[Annotation, uuid.UUID] | None] | None = None

    def prefetch(self, session: Session, caller_id: uuid.UUID) -> None:
        """The answer's first read."""
        self._read = repo.caller_and_assignment(session, self.query_id, caller_id)

    def __call__(self, session: Session, caller: Annotator) -> tuple[AnnotationRead, bool]:
        if self._read is None or self._read[0] is not caller:
            self.prefetch(session, caller.id)  # not prefetched in this session
        assert self._read is not None
        served = self._read[1]
        assignment, created = service.submit_annotation(
            session, caller, self.query_id, self.body, utcnow(), served
        )
        return AnnotationRead.model_validate(assignment), created


@router.put("/queries/{query_id}/annotation", response_model=AnnotationRead)
def revise_annotation(
    query_id: uuid.UUID, body: AnnotationUpdate, session: SessionDep, caller: CurrentAnnotator
) -> AnnotationRead:
    """Change the caller's answer (while its lease lasts, or the last one); history is kept."""
    assignment = service.revise_annotation(session, caller, query_id, body, utcnow())
    return AnnotationRead.model_validate(assignment)


@router.get("/projects/{project_id}/rationales", response_model=RationaleList)
def list_rationales(
    project_id: uuid.UUID,
    session: SessionDep,
    caller: CurrentAnnotator,
    prefix: str = Query(default="", max_length=200, pattern=NO_NUL),
    limit: int = Query(default=8, ge=1, le=50),
) -> RationaleList:
    """Earlier rationales containing ``prefix``: those starting with it first, then by use."""
    project = get_project(session, project_id, caller)
    terms = repo.rationale_suggestions(session, project.id, prefix.strip(), limit)
    return RationaleList(items=[RationaleSuggestion(text=t.text, uses=t.uses) for t in terms])
