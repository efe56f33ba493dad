"""Queries behind the quality report, its settings, gold pairs and repeat checks."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.annotation.repository import outstanding_select, segment_ready
from server.db.models import (
    Annotation,
    Annotator,
    Choice,
    GuidelineExample,
    Project,
    Query,
    RenderStatus,
    Trajectory,
)
from server.db.prepared import ByKey, Joined, columns_of
from server.db.quality_models import GoldPair, ProjectQuality, RepeatCheck

LABELLED = (Choice.LEFT, Choice.RIGHT, Choice.EQUAL)


@dataclass(frozen=True)
class AnswerRow:
    """An answered assignment with its annotator's name and its check, if it is one."""

    annotation: Annotation
    annotator_name: str
    gold_label: float | None
    repeat_of: uuid.UUID | None


def answer_rows(session: Session, project_id: uuid.UUID) -> list[AnswerRow]:
    """Every answered assignment of the project, oldest answer first."""
    stmt = (
        sa.select(Annotation, Annotator.name, GoldPair.label, RepeatCheck.original_id)
        .join(Query, Query.id == Annotation.query_id)
        .join(Annotator, Annotator.id == Annotation.annotator_id)
        .outerjoin(GoldPair, GoldPair.query_id == Query.id)
        .outerjoin(RepeatCheck, RepeatCheck.query_id == Query.id)
        .where(Query.project_id == project_id, Annotation.choice.is_not(None))
        .order_by(Annotation.answered_at, Annotation.id)
    )
    return [AnswerRow(*row) for row in session.execute(stmt).all()]


_QUALITY = ByKey(ProjectQuality)  # read on every lease


def quality_settings(session: Session, project_id: uuid.UUID) -> ProjectQuality | None:
    """The project's stored quality settings, if any were set."""
    return _QUALITY.get(session, project_id)


StoredQuality = tuple[float, float, bool]
"""A project's stored (gold rate, repeat rate, exclude flagged)."""


def _lease_start(outstanding: bool) -> Joined:
    """The caller, the project (by id, whoever the caller is), its stored quality settings
    and, with ``outstanding``, the caller's oldest outstanding assignment: one row, or none
    when the caller does not exist."""
    models = [Annotator, Project, *([Annotation] if outstanding else [])]
    project_id = sa.bindparam("project_id", type_=Project.id.type)
    statement = (
        sa.select(
            *(column for model in models for column in columns_of(model)),
            ProjectQuality.gold_rate,
            ProjectQuality.repeat_rate,
            ProjectQuality.exclude_flagged,
        )
        .select_from(Annotator)
        .outerjoin(Project, Project.id == project_id)
        .outerjoin(ProjectQuality, ProjectQuality.project_id == Project.id)
    )
    if outstanding:
        # Its own FROM (not correlated to the joined annotations): a primary-key lookup.
        held = outstanding_select([Annotation.id], False).correlate(None).scalar_subquery()
        statement = statement.outerjoin(Annotation, Annotation.id == held)
    caller_id = sa.bindparam("annotator_id", type_=Annotator.id.type)
    return Joined(models, statement.where(Annotator.id == caller_id))


# By whether the outstanding assignment is read too (not when the caller excludes some: the
# statement would take a list parameter, which a prepared statement cannot).
_LEASE_START = {True: _lease_start(True), False: _lease_start(False)}


@dataclass(frozen=True)
class LeaseStart:
    """What a lease reads first, in one round trip (:func:`lease_start`)."""

    caller: Annotator | None
    project: Project | None
    quality: StoredQuality | None  # None: never set
    outstanding: Annotation | None
    read_outstanding: bool  # False: ``outstanding`` was not read


def lease_start(
    session: Session,
    project_id: uuid.UUID,
    caller_id: uuid.UUID,
    now: datetime,
    *,
    outstanding: bool = True,
) -> LeaseStart:
    """The caller, the project, its stored quality settings and (``outstanding``) the caller's
    outstanding assignment at ``now``, in one statement; each is attached to the session as
    if loaded on its own, so a later ``ByKey.get`` of the caller sends nothing. A lease read
    them in four round trips."""
    params = {"project_id": project_id, "annotator_id": caller_id, "now": now}
    rows = _LEASE_START[outstanding].rows(session, params)
    if not rows:
        return LeaseStart(None, None, None, None, outstanding)
    caller, project, *held, gold_rate, repeat_rate, exclude_flagged = rows[0]
    quality = None if gold_rate is None else (gold_rate, repeat_rate, bool(exclude_flagged))
    return LeaseStart(caller, project, quality, held[0] if held else None, outstanding)


def gold_pairs(session: Session, project_id: uuid.UUID) -> list[GoldPair]:
    """The project's gold pairs, oldest first."""
    stmt = (
        sa.select(GoldPair)
        .join(Query, Query.id == GoldPair.query_id)
        .where(Query.project_id == project_id)
        .order_by(GoldPair.created_at, GoldPair.query_id)
    )
    return list(session.scalars(stmt))


def repeat_query_ids(session: Session, project_id: uuid.UUID) -> set[uuid.UUID]:
    """Queries of the project that are repeat checks."""
    stmt = (
        sa.select(RepeatCheck.query_id)
        .join(Query, Query.id == RepeatCheck.query_id)
        .where(Query.project_id == project_id)
    )
    return set(session.scalars(stmt))


def unserved_gold(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID
) -> list[uuid.UUID]:
    """Gold queries never served to this annotator whose two videos are ready.

    In two steps whose plans cannot read the queue: every gold pair's id (gold pairs are few),
    then those of them in this project that can be served, looked up by primary key. Joined
    in one statement, both planners started from the project's queries whenever the gold
    table looked larger than the project (SQLite 850 ms, PostgreSQL 660 ms a lease at 100k
    open pairs, measured).
    """
    gold = list(session.scalars(sa.select(GoldPair.query_id)))
    if not gold:
        return []
    served = sa.select(Annotation.id).where(
        Annotation.query_id == Query.id, Annotation.annotator_id == annotator_id
    )
    stmt = (
        sa.select(Query.id)
        .where(
            Query.id.in_(gold),
            Query.project_id == project_id,
            ~sa.exists(served),
            segment_ready(Query.segment_a_id),
            segment_ready(Query.segment_b_id),
        )
        .order_by(Query.created_at, Query.id)
    )
    return list(session.scalars(stmt))


REPEAT_POOL = 500
"""How many of an annotator's answers, newest first after the gap, a repeat is drawn from."""


def repeatable_answers(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, gap: int
) -> list[uuid.UUID]:
    """The annotator's labels on regular pairs that may be repeated, oldest first.

    Drawn from its ``REPEAT_POOL`` answers before its ``gap`` most recent ones (a repeat comes
    later), read newest first through ``ix_annotations_answered``: the whole history, read on
    every repeat, cost 9 ms at 1200 answers. Left out of those: answers already repeated,
    answers to check queries (gold pairs, repeats), and answers to the guidelines' example
    pairs (everyone was shown their answer, so a repeat tests nothing).
    """
    pool = (
        sa.select(Annotation.id.label("id"))
        .where(Annotation.annotator_id == annotator_id, Annotation.answered_at.is_not(None))
        .order_by(Annotation.answered_at.desc(), Annotation.id.desc())
        .offset(gap)
        .limit(REPEAT_POOL)
        .subquery("pool")
    )
    # Read from the pool (a derived table), each of its answers then by primary key. As
    # ``id IN (pool)`` the planner was free to start from all of the annotator's answers and
    # rescan the pool for each: with statistics older than the day's answers (autovacuum off,
    # or not yet come), PostgreSQL's cached plan did, 224 ms a repeat at 3,000 answers.
    stmt = (
        sa.select(Annotation.id)
        .select_from(pool)
        .join(Annotation, Annotation.id == pool.c.id)
        .join(Query, Query.id == Annotation.query_id)
        .where(
            Query.project_id == project_id,
            Annotation.choice.in_(LABELLED),
            ~sa.exists(
                sa.select(RepeatCheck.query_id).where(RepeatCheck.original_id == Annotation.id)
            ),
            ~sa.exists(sa.select(RepeatCheck.query_id).where(RepeatCheck.query_id == Query.id)),
            ~sa.exists(sa.select(GoldPair.query_id).where(GoldPair.query_id == Query.id)),
            ~sa.exists(
                sa.select(GuidelineExample.query_id).where(GuidelineExample.query_id == Query.id)
            ),
        )
        .order_by(Annotation.answered_at, Annotation.id)
    )
    return list(session.scalars(stmt))


def project_query(session: Session, project_id: uuid.UUID, query_id: uuid.UUID) -> Query | None:
    """The query, if it belongs to the project."""
    query = session.get(Query, query_id)
    return query if query is not None and query.project_id == project_id else None


def trajectory_rewards(session: Session, project_id: uuid.UUID) -> dict[uuid.UUID, list[float]]:
    """Per-step rewards (``meta["rewards"]``, one per step) of trajectories with a video."""
    stmt = sa.select(Trajectory.id, Trajectory.length, Trajectory.meta).where(
        Trajectory.project_id == project_id, Trajectory.render_status != RenderStatus.NONE
    )
    out = {}
    for traj_id, length, meta in session.execute(stmt):
        rewards = meta.get("rewards") if isinstance(meta, dict) else None
        if isinstance(rewards, list) and len(rewards) == length:
            out[traj_id] = rewards
    return out
