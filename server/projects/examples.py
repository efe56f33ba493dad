"""The guidelines' example pairs: queries of the project shown with their intended answer.

Setting the list replaces it. An example must be one of the project's queries, listed once,
and never a quality check: not a gold pair, not a pair with a gold pair's two segments (in
either order), not a repeat check, since the guidelines show every annotator its answer. The
other way round, :func:`server.quality.checks.mark_gold` refuses to make an example gold. An
example leaves the regular queue while it is one (see :class:`server.db.models.GuidelineExample`).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence

import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.annotation.repository import segments_by_id, set_required_annotations
from server.annotation.schemas import ShownSide
from server.db.models import GuidelineExample, Project, Query, Segment
from server.db.quality_models import GoldPair, RepeatCheck
from server.errors import InvalidInput
from server.projects.schemas import ExampleCreate, ExampleRead, ExamplesUpdate


def examples_of(session: Session, project_id: uuid.UUID) -> list[GuidelineExample]:
    """The project's example pairs, in order."""
    stmt = sa.select(GuidelineExample).where(GuidelineExample.project_id == project_id)
    return list(session.scalars(stmt.order_by(GuidelineExample.position)))


def set_examples(session: Session, project: Project, body: ExamplesUpdate) -> None:
    """Replace the project's examples after checking every item (nothing written on a refusal)."""
    queries = [_checked_query(session, project, body.items, i) for i in range(len(body.items))]
    old = {e.query_id: e for e in examples_of(session, project.id)}
    kept = {q.id for q in queries}
    for query_id, gone in old.items():
        if query_id not in kept:
            back = session.get_one(Query, query_id)
            set_required_annotations(session, back, gone.required_annotations)
            session.delete(gone)
    for position, (query, item) in enumerate(zip(queries, body.items, strict=True)):
        example = old.get(query.id)
        if example is None:
            example = GuidelineExample(
                query_id=query.id,
                project_id=project.id,
                required_annotations=query.required_annotations,
            )
            session.add(example)
        example.position, example.answer, example.rationale = position, item.answer, item.rationale
        set_required_annotations(session, query, 0)  # it leaves the queue while an example
    session.flush()


def _checked_query(
    session: Session, project: Project, items: Sequence[ExampleCreate], i: int
) -> Query:
    """Item ``i``'s query, or the refusal naming its field."""
    field, query_id = f"items.{i}.query_id", items[i].query_id
    if any(item.query_id == query_id for item in items[:i]):
        raise InvalidInput(field, f"query {query_id} is listed twice")
    query = session.get(Query, query_id)
    if query is None or query.project_id != project.id:
        raise InvalidInput(field, f"no query {query_id} in this project")
    if session.get(RepeatCheck, query.id) is not None:
        raise InvalidInput(field, "a repeat check cannot be an example")
    if session.get(GoldPair, query.id) is not None or _shares_gold_segments(session, query):
        raise InvalidInput(field, "a gold pair cannot be an example (it would show its answer)")
    return query


def _shares_gold_segments(session: Session, query: Query) -> bool:
    """Whether a gold pair of the project shows the same two segments (in either order)."""
    pair = (query.segment_a_id, query.segment_b_id)
    stmt = (
        sa.select(sa.func.count())
        .select_from(GoldPair)
        .join(Query, Query.id == GoldPair.query_id)
        .where(Query.project_id == query.project_id)
        .where(
            sa.or_(
                sa.and_(Query.segment_a_id == pair[0], Query.segment_b_id == pair[1]),
                sa.and_(Query.segment_a_id == pair[1], Query.segment_b_id == pair[0]),
            )
        )
    )
    return bool(session.scalar(stmt))


def example_segment_pairs(session: Session, project_id: uuid.UUID) -> list[set[uuid.UUID]]:
    """The two segment ids of each of the project's examples."""
    stmt = (
        sa.select(Query.segment_a_id, Query.segment_b_id)
        .join(GuidelineExample, GuidelineExample.query_id == Query.id)
        .where(GuidelineExample.project_id == project_id)
    )
    return [{a, b} for a, b in session.execute(stmt)]


def is_example(session: Session, query: Query) -> bool:
    """Whether the query, or a query with its two segments, is an example of its project."""
    pair = {query.segment_a_id, query.segment_b_id}
    return pair in example_segment_pairs(session, query.project_id)


def example_reads(session: Session, project_id: uuid.UUID, fps: int) -> list[ExampleRead]:
    """The examples as the guidelines show them (A on the left), with their video windows."""
    examples = examples_of(session, project_id)
    queries = [session.get_one(Query, e.query_id) for e in examples]
    ids = [s for q in queries for s in (q.segment_a_id, q.segment_b_id)]
    segments = segments_by_id(session, ids)
    return [
        ExampleRead(
            query_id=e.query_id,
            answer=e.answer,  # type: ignore[arg-type]  # stored from an ExampleAnswer
            rationale=e.rationale,
            fps=fps,
            left=shown_side(segments[q.segment_a_id], fps),
            right=shown_side(segments[q.segment_b_id], fps),
        )
        for e, q in zip(examples, queries, strict=True)
    ]


def shown_side(segment: Segment, fps: int) -> ShownSide:
    """What one side of the screen plays: the segment's window of its trajectory's video."""
    return ShownSide(
        video_url=f"/api/v1/trajectories/{segment.trajectory_id}/video",
        start_time=segment.start / fps,
        end_time=segment.end / fps,
        steps=segment.end - segment.start,
    )
