"""Routes: make pairs, serve the next query, submit or revise an answer, progress, autocomplete."""

from __future__ import annotations

import random
import uuid
from collections.abc import Callable
from datetime import timedelta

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
from server.db.models import Annotation, Annotator, Project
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
) -> Callable[[Session, Annotator], NextQuery]:
    """What ``POST /projects/{id}/queries/next`` does in its unit of work (the route's and the
    fast path's, :mod:`server.annotation.fast_path`)."""

    def work(session: Session, caller: Annotator) -> NextQuery:
        project, quality = project_for_lease(session, project_id, caller)
        now = utcnow()
        lease = timedelta(seconds=settings.lease_seconds)
        assignment = service.next_query(
            session, project, caller, body.exclude, now, lease, rng, quality
        )
        answered, open_ = repo.annotator_progress(session, project.id, caller.id, now)
        progress = Progress(answered=answered, open=open_)
        if assignment is None:
            reason = (
                "no open queries" if open_ == 0 else "open queries are waiting for their videos"
            )
            return NextQuery(query=None, progress=progress, reason=reason)
        served = _served(session, project, assignment, settings.video_fps)
        return NextQuery(query=served, progress=progress)

    return work


def _json(content: str, status_code: int = 200) -> Response:
    return Response(content, status_code=status_code, media_type="application/json")


def _served(session: Session, project: Project, assignment: Annotation, fps: int) -> ServedQuery:
    """The assignment's query as its annotator sees it (sides in the order it was shown)."""
    query, left, right = service.shown_segments(session, assignment)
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
        served = _served(session, project, a, settings.video_fps)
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


def answer_work(
    query_id: uuid.UUID, body: AnnotationCreate
) -> Callable[[Session, Annotator], tuple[AnnotationRead, bool]]:
    """What ``POST /queries/{id}/annotation`` does in its (durable) unit of work: the answer
    and whether this request recorded it (the route's and the fast path's)."""

    def work(session: Session, caller: Annotator) -> tuple[AnnotationRead, bool]:
        assignment, created = service.submit_annotation(session, caller, query_id, body, utcnow())
        return AnnotationRead.model_validate(assignment), created

    return work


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
