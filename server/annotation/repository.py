"""The annotation queries (SQL lives here only)."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Collection, Sequence
from datetime import datetime
from typing import Any, cast

import sqlalchemy as sa
from sqlalchemy import func, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Mapped, Session

from server.db.models import (
    Annotation,
    Annotator,
    Project,
    Query,
    RationaleTerm,
    RenderStatus,
    Segment,
    Trajectory,
)

SegmentKey = tuple[uuid.UUID, int, int]  # (trajectory id, start, end)


def _insert(session: Session) -> Callable[..., Any]:
    """The dialect's INSERT, which has ON CONFLICT."""
    return postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert


def ensure_segments(session: Session, keys: Collection[SegmentKey]) -> dict[SegmentKey, uuid.UUID]:
    """The ids of the segments with these keys, inserting the missing ones in one statement."""
    rows = [{"id": uuid.uuid4(), "trajectory_id": t, "start": a, "end": b} for t, a, b in keys]
    stmt = _insert(session)(cast(sa.Table, Segment.__table__)).on_conflict_do_nothing(
        index_elements=["trajectory_id", "start", "end"]
    )
    session.connection().execute(stmt, rows)
    columns = (Segment.trajectory_id, Segment.start, Segment.end)
    found = session.execute(select(Segment.id, *columns).where(sa.tuple_(*columns).in_(keys)))
    return {(t, a, b): sid for sid, t, a, b in found}


def insert_queries(session: Session, rows: Sequence[dict[str, Any]]) -> None:
    """Insert query rows (with their ids) in one executemany, counting those asking for labels.

    Every query that asks for labels is inserted here (generated gold pairs and repeats ask
    for none), so ``Project.labelled_pair_count`` stays the number of such queries.
    """
    table = cast(sa.Table, Query.__table__)
    session.connection().execute(sa.insert(table), rows)  # Core: no ORM bookkeeping
    counts: dict[uuid.UUID, int] = {}
    for row in rows:
        if int(row["required_annotations"]) > 0:
            counts[row["project_id"]] = counts.get(row["project_id"], 0) + 1
    for project_id, n in counts.items():
        count_labelled_pairs(session, project_id, n)


def refresh_statistics(session: Session) -> None:
    """Let PostgreSQL's planner see the queue's new size (``ANALYZE`` of the pair tables).

    Right after a large insert the planner still believes the project has a few dozen queries
    and sorts the whole queue for each lease instead of reading ``ix_queries_serving`` in order
    (633 ms against 0.6 ms per lease at 10k pairs, measured) until autovacuum's next analyse,
    which never comes for a table as small as a project's trajectories. SQLite's plans here do
    not depend on statistics, so nothing is done there.
    """
    if session.get_bind().dialect.name == "postgresql":
        session.execute(sa.text("ANALYZE queries, segments, annotations, trajectories"))


def set_required_annotations(session: Session, query: Query, required: int) -> None:
    """Change how many labels an existing query asks for, keeping the project's count.

    The one way to do it (a query marked gold, made a guideline example, or no longer one).
    The count is updated first: its UPDATE autoflushes, and the query's new value follows.
    """
    asked, asks = query.required_annotations > 0, required > 0
    if asked != asks:
        count_labelled_pairs(session, query.project_id, 1 if asks else -1)
    query.required_annotations = required


def count_labelled_pairs(session: Session, project_id: uuid.UUID, change: int) -> None:
    """Add ``change`` to the project's count of queries that ask for labels.

    Called by :func:`insert_queries` and :func:`set_required_annotations`.
    """
    session.execute(
        sa.update(Project)
        .where(Project.id == project_id)
        .values(labelled_pair_count=Project.labelled_pair_count + change)
        .execution_options(synchronize_session=False)
    )


def _active(now: datetime | sa.BindParameter[datetime]) -> sa.ColumnElement[bool]:
    """An assignment that counts towards a query's quota: answered, or leased and unexpired."""
    return sa.or_(Annotation.choice.is_not(None), Annotation.lease_until > now)


# The serving path's statements are built once, with bound parameters, and executed with
# values: building a statement and its cache key costs several times what SQLite then does
# with it (a lease's quota check: 0.74-0.88 ms built per call, 0.12-0.16 ms prebuilt).
_NOW = sa.bindparam("now", type_=Annotation.lease_until.type)
_QUERY_ID = sa.bindparam("query_id", type_=Query.id.type)
_ANNOTATOR_ID = sa.bindparam("annotator_id", type_=Annotation.annotator_id.type)
_PROJECT_ID = sa.bindparam("project_id", type_=Query.project_id.type)
_EXCLUDE = sa.bindparam("exclude", type_=Query.id.type, expanding=True)


_MINE = sa.case((Annotation.annotator_id == _ANNOTATOR_ID, 1), else_=0)
_ROOM_FOR = (
    select(
        Query.required_annotations
        - func.coalesce(func.sum(sa.case((_active(_NOW), 1), else_=0)), 0),
        func.sum(_MINE),
    )
    .select_from(Query)
    .outerjoin(Annotation, Annotation.query_id == Query.id)
    .where(Query.id == _QUERY_ID)
    .group_by(Query.id)
)


def room_for(session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID, now: datetime) -> bool:
    """Whether the query still needs this annotator: below its quota of active assignments
    and never served to it (one statement; the caller holds the query's row lock)."""
    params = {"query_id": query_id, "annotator_id": annotator_id, "now": now}
    room, mine = session.execute(_ROOM_FOR, params).one()
    return bool(room > 0 and not mine)


def segment_ready(
    segment_id: sa.ColumnElement[uuid.UUID] | Mapped[uuid.UUID],
) -> sa.ColumnElement[bool]:
    """Whether the segment's video is rendered: one primary-key lookup per candidate row.

    Correlated rather than ``IN (every ready segment)``, which SQLite materialised by scanning
    all trajectories on every lease.
    """
    return sa.exists(
        select(Segment.id)
        .join(Trajectory, Trajectory.id == Segment.trajectory_id)
        .where(Segment.id == segment_id, Trajectory.render_status == RenderStatus.READY)
    )


def _candidates(skip_locked: bool) -> sa.Select[Query]:
    held = select(func.count()).where(Annotation.query_id == Query.id, _active(_NOW))
    mine = select(Annotation.id).where(
        Annotation.query_id == Query.id, Annotation.annotator_id == _ANNOTATOR_ID
    )
    return (
        select(Query)
        .where(
            Query.project_id == _PROJECT_ID,
            ~sa.exists(mine),
            held.scalar_subquery() < Query.required_annotations,
            segment_ready(Query.segment_a_id),
            segment_ready(Query.segment_b_id),
            Query.id.not_in(_EXCLUDE),
        )
        .order_by(Query.priority.desc(), Query.created_at, Query.id)
        .limit(sa.bindparam("limit", type_=sa.Integer))
        .with_for_update(skip_locked=skip_locked, of=Query)
    )


_CANDIDATES = {skip: _candidates(skip) for skip in (True, False)}


def lock_candidates(
    session: Session,
    project_id: uuid.UUID,
    annotator_id: uuid.UUID,
    now: datetime,
    exclude: Sequence[uuid.UUID],
    limit: int,
    skip_locked: bool = True,
) -> list[Query]:
    """Queries this annotator never got, with room left and both videos ready, row-locked.

    Read in serving order through ``ix_queries_serving``, so the database stops at the first
    ``limit`` matches instead of sorting the whole queue.

    On PostgreSQL ``skip_locked`` passes over rows another request holds (``False`` waits for
    them); SQLite serialises writers instead. The caller re-checks the quota after locking.
    """
    params = {
        "project_id": project_id,
        "annotator_id": annotator_id,
        "now": now,
        "exclude": list(exclude),
        "limit": limit,
    }
    return list(session.scalars(_CANDIDATES[skip_locked], params))


_OUTSTANDING = (
    select(Annotation)
    .where(
        Annotation.annotator_id == _ANNOTATOR_ID,
        Annotation.choice.is_(None),
        Annotation.lease_until > _NOW,
        Annotation.query_id.not_in(_EXCLUDE),
    )
    .order_by(Annotation.shown_at, Annotation.id)
    .limit(1)
)


def outstanding_assignment(
    session: Session, annotator_id: uuid.UUID, now: datetime, exclude: Sequence[uuid.UUID]
) -> Annotation | None:
    """The annotator's oldest unanswered, unexpired assignment not in ``exclude``."""
    params = {"annotator_id": annotator_id, "now": now, "exclude": list(exclude)}
    return session.scalars(_OUTSTANDING, params).first()


def assignment(session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID) -> Annotation | None:
    """The annotator's assignment to the query, if it was served."""
    stmt = select(Annotation).where(
        Annotation.query_id == query_id, Annotation.annotator_id == annotator_id
    )
    return session.scalar(stmt)


_ASSIGNMENT_IN_PROJECT = (
    select(Annotation, Query.project_id)
    .join(Query, Query.id == Annotation.query_id)
    .where(Annotation.query_id == _QUERY_ID, Annotation.annotator_id == _ANNOTATOR_ID)
)


def assignment_in_project(
    session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID
) -> tuple[Annotation, uuid.UUID] | None:
    """The annotator's assignment to the query and the query's project, if it was served."""
    params = {"query_id": query_id, "annotator_id": annotator_id}
    row = session.execute(_ASSIGNMENT_IN_PROJECT, params).first()
    return None if row is None else (row[0], row[1])


_KEY = sa.bindparam("key", type_=Annotation.idempotency_key.type)
_KEY_ELSEWHERE = select(Annotation.id).where(
    Annotation.annotator_id == _ANNOTATOR_ID,
    Annotation.idempotency_key == _KEY,
    Annotation.query_id != _QUERY_ID,
)


def key_used_elsewhere(
    session: Session, annotator_id: uuid.UUID, key: str, query_id: uuid.UUID
) -> bool:
    """Whether the annotator already used this idempotency key for another query."""
    params = {"annotator_id": annotator_id, "key": key, "query_id": query_id}
    return session.scalar(_KEY_ELSEWHERE, params) is not None


ANSWER_FIELDS = ("choice", "rationale", "replays", "answered_at", "idempotency_key", "shown_at")
"""What :func:`complete_assignment` writes, every one of them each time."""

_COMPLETE = (
    sa.update(Annotation)
    .where(Annotation.id == sa.bindparam("assignment_id", type_=Annotation.id.type))
    .where(Annotation.choice.is_(None))
    .values(
        {
            name: sa.bindparam(f"new_{name}", type_=getattr(Annotation, name).type)
            for name in ANSWER_FIELDS
        }
    )
    .returning(Annotation)
    .execution_options(synchronize_session=False, populate_existing=True)
)


def complete_assignment(
    session: Session, assignment_id: uuid.UUID, values: dict[str, object]
) -> bool:
    """Record the answer (every field of :data:`ANSWER_FIELDS`) unless one is already there;
    True when this call recorded it. ``RETURNING`` refreshes the loaded assignment."""
    params = {f"new_{name}": values[name] for name in ANSWER_FIELDS}
    return (
        session.scalars(_COMPLETE, {"assignment_id": assignment_id, **params}).first() is not None
    )


def last_answer_id(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID
) -> uuid.UUID | None:
    """The annotator's most recently answered assignment in the project."""
    stmt = (
        select(Annotation.id)
        .join(Query, Query.id == Annotation.query_id)
        .where(Query.project_id == project_id, Annotation.annotator_id == annotator_id)
        .where(Annotation.answered_at.is_not(None))
        .order_by(Annotation.answered_at.desc(), Annotation.id.desc())
        .limit(1)
    )
    return session.scalar(stmt)


def revisable_answers(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, now: datetime, limit: int
) -> list[Annotation]:
    """The annotator's answers in the project whose lease has not ended, and its last answer,
    newest first (at most ``limit``)."""
    last = last_answer_id(session, project_id, annotator_id)
    stmt = (
        select(Annotation)
        .join(Query, Query.id == Annotation.query_id)
        .where(Query.project_id == project_id, Annotation.annotator_id == annotator_id)
        .where(Annotation.answered_at.is_not(None))
        .where(sa.or_(Annotation.lease_until > now, Annotation.id == last))
        .order_by(Annotation.answered_at.desc(), Annotation.id.desc())
        .limit(limit)
    )
    return list(session.scalars(stmt))


def _upsert_rationale(insert: Callable[..., Any]) -> Any:
    uses = sa.bindparam("now", type_=RationaleTerm.last_used_at.type)
    stmt = insert(RationaleTerm).values(
        id=sa.bindparam("term_id", type_=RationaleTerm.id.type),
        project_id=sa.bindparam("project_id", type_=RationaleTerm.project_id.type),
        text=sa.bindparam("text", type_=RationaleTerm.text.type),
        uses=1,
        last_used_at=uses,
    )
    return stmt.on_conflict_do_update(
        index_elements=["project_id", "text"],
        set_={"uses": RationaleTerm.uses + 1, "last_used_at": uses},
    )


_UPSERT_RATIONALE = {
    "postgresql": _upsert_rationale(postgresql.insert),
    "sqlite": _upsert_rationale(sqlite.insert),
}


def upsert_rationale(session: Session, project_id: uuid.UUID, text: str, now: datetime) -> None:
    """Count one more use of ``text`` in the project's vocabulary (insert or increment)."""
    dialect = session.get_bind().dialect.name
    params = {"term_id": uuid.uuid4(), "project_id": project_id, "text": text, "now": now}
    session.execute(_UPSERT_RATIONALE[dialect], params)


def forget_rationale_use(session: Session, project_id: uuid.UUID, text: str) -> None:
    """Count one use less of ``text`` (an answer that used it was changed)."""
    stmt = (
        sa.update(RationaleTerm)
        .where(RationaleTerm.project_id == project_id, RationaleTerm.text == text)
        .where(RationaleTerm.uses > 0)
        .values(uses=RationaleTerm.uses - 1)
        .execution_options(synchronize_session=False)
    )
    session.execute(stmt)


def rationale_suggestions(
    session: Session, project_id: uuid.UUID, prefix: str, limit: int
) -> list[RationaleTerm]:
    """The project's rationales containing ``prefix`` (case-insensitive), most used first.

    Those that start with ``prefix`` come before those that only contain it.
    """
    stmt = select(RationaleTerm).where(
        RationaleTerm.project_id == project_id, RationaleTerm.uses > 0
    )
    order: list[sa.ColumnElement[Any]] = []
    if prefix:
        text = func.lower(RationaleTerm.text)
        stmt = stmt.where(text.contains(prefix.lower(), autoescape=True))
        starts = text.startswith(prefix.lower(), autoescape=True)
        order.append(sa.case((starts, 0), else_=1))
    order += [RationaleTerm.uses.desc(), RationaleTerm.last_used_at.desc()]
    order.append(RationaleTerm.text.asc())
    return list(session.scalars(stmt.order_by(*order).limit(limit)))


_SEGMENTS = select(Segment).where(
    Segment.id.in_(sa.bindparam("ids", type_=Segment.id.type, expanding=True))
)


def segments_by_id(session: Session, ids: Sequence[uuid.UUID]) -> dict[uuid.UUID, Segment]:
    """Segments keyed by id."""
    return {s.id: s for s in session.scalars(_SEGMENTS, {"ids": list(ids)})}


def _in_project(project_id: uuid.UUID | sa.BindParameter[uuid.UUID]) -> sa.ColumnElement[bool]:
    """The annotation's query belongs to the project: one primary-key lookup per annotation."""
    return sa.exists(
        select(Query.id).where(Query.id == Annotation.query_id, Query.project_id == project_id)
    )


def _progress_statement() -> sa.Select[Any]:
    """The caller's answered and held counts, and the project's count less the pairs closed
    to the caller: :func:`annotator_progress` in one statement."""
    answered = func.count(Annotation.choice)
    holding = func.sum(
        sa.case((sa.and_(Annotation.choice.is_(None), Annotation.lease_until > _NOW), 1), else_=0)
    )
    mine = select(answered, func.coalesce(holding, 0)).where(
        Annotation.annotator_id == _ANNOTATOR_ID, _in_project(_PROJECT_ID)
    )
    required = (
        select(Query.required_annotations).where(Query.id == Annotation.query_id).scalar_subquery()
    )
    is_active = sa.case((_active(_NOW), 1), else_=0)
    project_annotators = select(Annotator.id).where(Annotator.project_id == _PROJECT_ID)
    closed = (
        select(Annotation.query_id)
        .where(Annotation.annotator_id.in_(project_annotators), _in_project(_PROJECT_ID))
        .group_by(Annotation.query_id)
        .having(
            func.max(required) > 0,  # gold pairs and repeats are not in the count
            sa.or_(func.sum(_MINE) > 0, func.sum(is_active) >= func.max(required)),
        )
        .subquery()
    )
    n_closed = select(func.count()).select_from(closed).scalar_subquery()
    room = select(Project.labelled_pair_count - n_closed).where(Project.id == _PROJECT_ID)
    return mine.add_columns(room.scalar_subquery())


_PROGRESS = _progress_statement()


def annotator_progress(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, now: datetime
) -> tuple[int, int]:
    """(queries the annotator answered, queries open to it: held by it or with room left).

    Open = the project's pairs that ask for labels (``Project.labelled_pair_count``) less those
    closed to this annotator (ever served to it, or held or answered by their quota of
    others), read from the annotations of the project's annotators: the cost follows the
    labels given, not the queue's size. Gold pairs and repeats ask for no label of their own,
    so they are neither counted nor closed. Reading them through a join from the queries let
    SQLite's planner start from the project's queries and read the whole queue.
    """
    params = {"project_id": project_id, "annotator_id": annotator_id, "now": now}
    answered, holding, room = session.execute(_PROGRESS, params).one()
    return int(answered), int(holding) + int(room or 0)


def query_count(session: Session, project_id: uuid.UUID) -> int:
    """How many queries the project has."""
    return int(session.scalar(select(func.count()).where(Query.project_id == project_id)) or 0)
