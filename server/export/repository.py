"""Queries behind the exports and the statistics."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import Row, select
from sqlalchemy.orm import Session, aliased

from server.db.models import (
    Annotation,
    AnnotationRevision,
    Annotator,
    Choice,
    Query,
    Segment,
    Trajectory,
)


@dataclass(frozen=True)
class LabelRow:
    """One answered assignment with everything the exports need."""

    annotation: Annotation
    query: Query
    annotator_name: str
    seg_a: Segment
    seg_b: Segment
    hash_a: str
    hash_b: str


def answered_rows(session: Session, project_id: uuid.UUID) -> list[LabelRow]:
    """Every answered assignment of the project, in answer order."""
    seg_a, seg_b = aliased(Segment), aliased(Segment)
    traj_a, traj_b = aliased(Trajectory), aliased(Trajectory)
    stmt = (
        select(
            Annotation,
            Query,
            Annotator.name,
            seg_a,
            seg_b,
            traj_a.content_hash,
            traj_b.content_hash,
        )
        .join(Query, Query.id == Annotation.query_id)
        .join(Annotator, Annotator.id == Annotation.annotator_id)
        .join(seg_a, seg_a.id == Query.segment_a_id)
        .join(seg_b, seg_b.id == Query.segment_b_id)
        .join(traj_a, traj_a.id == seg_a.trajectory_id)
        .join(traj_b, traj_b.id == seg_b.trajectory_id)
        .where(Query.project_id == project_id, Annotation.choice.is_not(None))
        .order_by(Annotation.answered_at, Annotation.id)
    )
    return [LabelRow(*row) for row in session.execute(stmt).all()]


def revisions_by_annotation(
    session: Session, rows: list[LabelRow]
) -> dict[uuid.UUID, list[AnnotationRevision]]:
    """The earlier answers of these rows' annotations, oldest first."""
    ids = [r.annotation.id for r in rows]
    out: dict[uuid.UUID, list[AnnotationRevision]] = {}
    for start in range(0, len(ids), 500):  # stay under the bound-parameter limits
        stmt = (
            select(AnnotationRevision)
            .where(AnnotationRevision.annotation_id.in_(ids[start : start + 500]))
            .order_by(AnnotationRevision.revised_at, AnnotationRevision.id)
        )
        for rev in session.scalars(stmt):
            out.setdefault(rev.annotation_id, []).append(rev)
    return out


def assignment_rows(
    session: Session, project_id: uuid.UUID
) -> list[Row[tuple[uuid.UUID, str, Choice | None, datetime, datetime | None, datetime]]]:
    """(annotator id, name, choice, shown, answered, lease) of every assignment."""
    stmt = (
        select(Annotation.annotator_id, Annotator.name, Annotation.choice)
        .add_columns(Annotation.shown_at, Annotation.answered_at, Annotation.lease_until)
        .join(Query, Query.id == Annotation.query_id)
        .join(Annotator, Annotator.id == Annotation.annotator_id)
        .where(Query.project_id == project_id)
    )
    return list(session.execute(stmt).all())
