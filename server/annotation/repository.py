"""The annotation queries (SQL lives here only)."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Collection, Sequence
from datetime import datetime
from typing import Any, cast

import sqlalchemy as sa
from sqlalchemy import func, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Mapped, Session, SessionTransaction, make_transient_to_detached
from sqlalchemy.orm.attributes import set_committed_value

from server.db.models import (
    FULL_PAIR_SHARDS,
    Annotation,
    Annotator,
    AnnotatorCount,
    FullPairCount,
    Project,
    Query,
    RationaleTerm,
    RenderStatus,
    Segment,
    Trajectory,
)
from server.db.prepared import ByKey, Joined, Loader, Prepared, Rows, columns_of
from server.db.session import with_commit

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
        # Not an empty annotations table: statistics saying "empty" made the plans that the
        # first labels cache (psycopg prepares a statement after five runs) scan the whole
        # table for each candidate's room as it grew, until autovacuum came; never analysed,
        # the planner assumes a table of some size and uses its indexes. At 20 annotators on
        # a fresh database: the candidate scan 0.84-0.88 against 0.08 ms, the progress count
        # 0.54-0.57 against 0.14 ms (results/annotation/README.md).
        answered = session.execute(select(Annotation.id).limit(1)).first() is not None
        tables = ["queries", "segments", "trajectories"] + (["annotations"] if answered else [])
        session.execute(sa.text(f"ANALYZE {', '.join(tables)}"))


def set_required_annotations(session: Session, query: Query, required: int) -> None:
    """Change how many labels an existing query asks for, keeping the project's count.

    The one way to do it (a query marked gold, made a guideline example, or no longer one).
    The count is updated first: its UPDATE autoflushes, and the query's new value follows.
    """
    asked, asks = query.required_annotations > 0, required > 0
    if asked != asks:
        count_labelled_pairs(session, query.project_id, 1 if asks else -1)
    # The answers as they are now, the row locked so that no submit crosses the quota meanwhile.
    session.refresh(query, ["answered_count"], with_for_update=True)
    answered = query.answered_count
    was_full, is_full = 0 < query.required_annotations <= answered, 0 < required <= answered
    if was_full != is_full:
        _count_full_pairs(session, query.project_id, query.id, 1 if is_full else -1)
    # The counts of the annotators it was served to (written at commit: count_annotator).
    served, full = int(asks) - int(asked), int(is_full) - int(was_full)
    count_served_to(session, query.project_id, query.id, served=served, served_full=full)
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


def _count_full_pairs(
    session: Session, project_id: uuid.UUID, query_id: uuid.UUID, change: int
) -> None:
    """Add ``change`` to the project's count of pairs whose quota is answered, in the query's
    shard (:class:`FullPairCount`)."""
    params = {"project_id": project_id, "shard": full_pair_shard(query_id), "change": change}
    _run(session, _COUNT_FULL[session.get_bind().dialect.name], params)


def full_pair_shard(query_id: uuid.UUID) -> int:
    """The shard of ``FullPairCount`` that counts ``query_id``."""
    return query_id.int % FULL_PAIR_SHARDS


def _count_full(insert: Callable[..., Any]) -> Any:
    stmt = insert(FullPairCount).values(
        project_id=sa.bindparam("project_id"),
        shard=sa.bindparam("shard"),
        pairs=sa.bindparam("change"),
    )
    return stmt.on_conflict_do_update(
        index_elements=[FullPairCount.project_id, FullPairCount.shard],
        set_={"pairs": FullPairCount.pairs + stmt.excluded.pairs},
    )


_COUNT_FULL = {"postgresql": _count_full(postgresql.insert), "sqlite": _count_full(sqlite.insert)}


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


def _run(session: Session, statement: Any, params: dict[str, Any]) -> Rows:
    """A prebuilt statement that returns no ORM objects, run on the session's connection.

    Run as :class:`server.db.prepared.Prepared` (compiled once, executed on the DB-API
    cursor): the ORM's execution (``Session.execute``) of the same statement cost 2-4x what
    Core's did (282 against 91 µs for the answer count's ``UPDATE … RETURNING``, 410 against
    95 µs for the rationale upsert, SQLite, timed alone), and Core's cost 50-90 µs more than
    the driver's. Pending ORM changes are flushed first, as ``Session.execute`` does (free
    when there are none).
    """
    session.flush()
    prepared = _PREPARED.get(id(statement))
    if prepared is None or prepared.statement is not statement:
        prepared = _PREPARED[id(statement)] = Prepared(statement)
    return prepared.run(session.connection(), params)


# The module's own statements (built once, kept for the process's life), by identity.
_PREPARED: dict[int, Prepared] = {}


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


def _candidates(
    selected: Sequence[Any], skip_locked: bool, excluding: bool, limit: int | None = None
) -> sa.Select[Any]:
    """The candidate scan of :func:`lock_candidates`; ``limit`` written into the statement,
    or (None) bound as ``limit``."""
    held = select(func.count()).where(Annotation.query_id == Query.id, _active(_NOW))
    mine = select(Annotation.id).where(
        Annotation.query_id == Query.id, Annotation.annotator_id == _ANNOTATOR_ID
    )
    return (
        select(*selected)
        .where(
            Query.project_id == _PROJECT_ID,
            # First, and cheap: the queue's head fills with answered pairs as the day goes on,
            # and the scan passes them on a column test instead of two subqueries each.
            Query.answered_count < Query.required_annotations,
            ~sa.exists(mine),
            held.scalar_subquery() < Query.required_annotations,
            segment_ready(Query.segment_a_id),
            segment_ready(Query.segment_b_id),
            Query.id.not_in(_EXCLUDE) if excluding else sa.true(),
        )
        .order_by(Query.priority.desc(), Query.created_at, Query.id)
        .limit(
            sa.bindparam("limit", type_=sa.Integer)
            if limit is None
            else sa.literal_column(str(int(limit)), sa.Integer)
        )
        .with_for_update(skip_locked=skip_locked, of=Query)
    )


# Without exclusions, the common case, the statement has no list parameter and runs prepared
# (server.db.prepared), one statement by (skip_locked, limit): with the LIMIT a parameter,
# PostgreSQL's generic plan is costed for a tenth of the queue against a custom plan's few
# rows, so it planned the scan at every lease (0.6-0.8 ms of its CPU, 655 custom plans of 655
# in pg_prepared_statements); written in, the generic plan is taken from the sixth use.
# results/annotation/README.md, "the candidate scan planned once". With exclusions, through
# the ORM.
_CANDIDATES: dict[tuple[bool, int], Loader[Query]] = {}
_CANDIDATES_EXCLUDING = {skip: _candidates([Query], skip, True) for skip in (True, False)}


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
    params = {"project_id": project_id, "annotator_id": annotator_id, "now": now}
    if exclude:
        statement = _CANDIDATES_EXCLUDING[skip_locked]
        bound = {**params, "limit": limit, "exclude": list(exclude)}
        return list(session.scalars(statement, bound))
    loader = _CANDIDATES.get((skip_locked, limit))
    if loader is None:  # a few (skip_locked, limit) pairs in all: LOCK_BATCH and 1
        loader = Loader(Query, _candidates(columns_of(Query), skip_locked, False, limit))
        loader = _CANDIDATES.setdefault((skip_locked, limit), loader)
    return loader.all(session, params)


def outstanding_select(selected: Sequence[Any], excluding: bool) -> sa.Select[Any]:
    """The annotator's oldest unanswered, unexpired assignment (binds ``annotator_id``,
    ``now`` and, ``excluding``, ``exclude``)."""
    return (
        select(*selected)
        .where(
            Annotation.annotator_id == _ANNOTATOR_ID,
            Annotation.choice.is_(None),
            Annotation.lease_until > _NOW,
            Annotation.query_id.not_in(_EXCLUDE) if excluding else sa.true(),
        )
        .order_by(Annotation.shown_at, Annotation.id)
        .limit(1)
    )


_OUTSTANDING = Loader(Annotation, outstanding_select(columns_of(Annotation), False))
_OUTSTANDING_EXCLUDING = outstanding_select([Annotation], True)


def outstanding_assignment(
    session: Session, annotator_id: uuid.UUID, now: datetime, exclude: Sequence[uuid.UUID]
) -> Annotation | None:
    """The annotator's oldest unanswered, unexpired assignment not in ``exclude``."""
    params = {"annotator_id": annotator_id, "now": now}
    if exclude:
        return session.scalars(_OUTSTANDING_EXCLUDING, {**params, "exclude": list(exclude)}).first()
    return _OUTSTANDING.first(session, params)


_LEASE_VALUES = {c.name: sa.bindparam(c.name, type_=c.type) for c in Annotation.__table__.columns}
_INSERT_ASSIGNMENT = sa.insert(Annotation).values(_LEASE_VALUES)


def _insert_if_room() -> sa.Insert:
    """The lease's ``INSERT``, made only while the query needs this annotator: below its quota
    of active assignments and never served to it (what the serving path re-checks under the
    row lock, in the same statement)."""
    held = select(func.count()).where(
        Annotation.query_id == _LEASE_VALUES["query_id"], _active(_LEASE_VALUES["shown_at"])
    )
    required = select(Query.required_annotations).where(Query.id == _LEASE_VALUES["query_id"])
    mine = sa.exists().where(
        Annotation.query_id == _LEASE_VALUES["query_id"],
        Annotation.annotator_id == _LEASE_VALUES["annotator_id"],
    )
    room = required.scalar_subquery() - held.scalar_subquery() > 0
    values = select(*_LEASE_VALUES.values()).where(room, ~mine)
    return sa.insert(Annotation).from_select(list(_LEASE_VALUES), values).returning(Annotation.id)


_INSERT_IF_ROOM = _insert_if_room()
ASSIGNMENT_DEFAULTS: dict[str, Any] = {
    "choice": None,
    "rationale": "",
    "answered_at": None,
    "replays": 0,
    "idempotency_key": None,
}
"""Every column of a new assignment that its lease does not set: written explicitly, so the
object attached by :func:`insert_assignment` holds what the row holds."""


def insert_assignment(
    session: Session, *, if_room: bool = False, **lease: Any
) -> Annotation | None:
    """Insert a new assignment (unanswered) with one Core statement and return it attached to
    the session as persistent, as if loaded: no flush, no second INSERT.

    With ``if_room``, only while the query still needs this annotator (below its quota of
    active assignments counted at ``shown_at``, and never served to it), else None: the check
    a concurrent lease may have changed since the candidate scan, in the same round trip.
    """
    values = {"id": uuid.uuid4(), **ASSIGNMENT_DEFAULTS, **lease}
    if if_room:
        if _run(session, _INSERT_IF_ROOM, values).first() is None:
            return None
    else:
        _run(session, _INSERT_ASSIGNMENT, values)
    assignment = Annotation(**values)
    make_transient_to_detached(assignment)
    session.add(assignment)
    return assignment


def assignment(session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID) -> Annotation | None:
    """The annotator's assignment to the query, if it was served."""
    stmt = select(Annotation).where(
        Annotation.query_id == query_id, Annotation.annotator_id == annotator_id
    )
    return session.scalar(stmt)


_ASSIGNMENT_IN_PROJECT = Loader(
    Annotation,
    select(*columns_of(Annotation), Query.project_id)
    .join(Query, Query.id == Annotation.query_id)
    .where(Annotation.query_id == _QUERY_ID, Annotation.annotator_id == _ANNOTATOR_ID),
)


def assignment_in_project(
    session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID
) -> tuple[Annotation, uuid.UUID] | None:
    """The annotator's assignment to the query and the query's project, if it was served."""
    params = {"query_id": query_id, "annotator_id": annotator_id}
    rows = _ASSIGNMENT_IN_PROJECT.rows(session, params)
    return (rows[0][0], rows[0][1]) if rows else None


_CALLER_AND_ASSIGNMENT = Joined(
    [Annotator, Annotation],
    select(*columns_of(Annotator), *columns_of(Annotation), Query.project_id)
    .select_from(Annotator)
    .outerjoin(
        Annotation,
        sa.and_(Annotation.query_id == _QUERY_ID, Annotation.annotator_id == Annotator.id),
    )
    .outerjoin(Query, Query.id == Annotation.query_id)
    .where(Annotator.id == _ANNOTATOR_ID),
)


def caller_and_assignment(
    session: Session, query_id: uuid.UUID, annotator_id: uuid.UUID
) -> tuple[Annotator | None, tuple[Annotation, uuid.UUID] | None]:
    """The annotator (None if there is none) and :func:`assignment_in_project`, in one
    statement (an answer's first read); both attached as if loaded on their own."""
    rows = _CALLER_AND_ASSIGNMENT.rows(
        session, {"query_id": query_id, "annotator_id": annotator_id}
    )
    if not rows:
        return None, None
    caller, assignment, project_id = rows[0]
    return caller, (None if assignment is None else (assignment, project_id))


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
    return _run(session, _KEY_ELSEWHERE, params).first() is not None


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
)
"""The answer written unless one is there (its ``RETURNING`` added where it is used)."""


_COUNT_ANSWER = (
    sa.update(Query)
    .where(Query.id == _QUERY_ID)
    .values(answered_count=Query.answered_count + 1)
    .returning(Query.answered_count, Query.required_annotations)
    .execution_options(synchronize_session=False)
)


def _answer_in_one() -> Any:
    """PostgreSQL's answer in one statement (:func:`complete_assignment`).

    ``done`` writes the answer unless one is there; ``counted`` counts it on the query (its
    row lock taken here, after the assignment's, as in the five statements), saying whether
    it filled the quota; from ``counted``, ``full`` counts a filled pair in the project's
    shard and ``term`` the rationale's use. The rows: (filled, an annotator the query was
    served to), one for each such annotator when it filled, one (filled, NULL) otherwise; none
    when the assignment was answered already. Every transaction takes its locks in this one
    statement's order (assignment, query, then the shard and the term), so answers cannot
    deadlock on them; the annotators' counts come last, at commit (:func:`_write_counts`).
    """
    project_id = sa.bindparam("project_id", type_=Query.project_id.type)
    done = _COMPLETE.returning(Annotation.query_id).cte("done")
    filled = sa.and_(
        Query.answered_count == Query.required_annotations, Query.required_annotations > 0
    )
    counted = (
        sa.update(Query)
        .where(Query.id == done.c.query_id)
        .values(answered_count=Query.answered_count + 1)
        .returning(filled.label("filled"))
        .cte("counted")
    )
    shard = sa.bindparam("shard", type_=FullPairCount.shard.type)
    full_rows = select(project_id, shard, sa.literal(1)).where(counted.c.filled)
    add_full = postgresql.insert(FullPairCount).from_select(
        [FullPairCount.project_id, FullPairCount.shard, FullPairCount.pairs], full_rows
    )
    full = add_full.on_conflict_do_update(
        index_elements=[FullPairCount.project_id, FullPairCount.shard],
        set_={"pairs": FullPairCount.pairs + add_full.excluded.pairs},
    ).cte("full")
    text = sa.bindparam("text", type_=RationaleTerm.text.type)
    now = sa.bindparam("now", type_=RationaleTerm.last_used_at.type)
    term_id = sa.bindparam("term_id", type_=RationaleTerm.id.type)
    term_rows = select(term_id, project_id, text, sa.literal(1), now).select_from(counted)
    term_rows = term_rows.where(text != "")
    add_term = postgresql.insert(RationaleTerm).from_select(
        [
            RationaleTerm.id,
            RationaleTerm.project_id,
            RationaleTerm.text,
            RationaleTerm.uses,
            RationaleTerm.last_used_at,
        ],
        term_rows,
    )
    term = add_term.on_conflict_do_update(
        index_elements=[RationaleTerm.project_id, RationaleTerm.text],
        set_={"uses": RationaleTerm.uses + 1, "last_used_at": add_term.excluded.last_used_at},
    ).cte("term")
    served = sa.and_(counted.c.filled, Annotation.query_id == _QUERY_ID)
    return (
        select(counted.c.filled, Annotation.annotator_id)
        .select_from(counted.outerjoin(Annotation, served))
        .add_cte(full, term)
    )


_ANSWER_IN_ONE = _answer_in_one()
_COMPLETE_RETURNING_ID = _COMPLETE.returning(Annotation.id)


def complete_assignment(
    session: Session,
    assignment: Annotation,
    project_id: uuid.UUID,
    values: dict[str, object],
    term: str,
    now: datetime,
) -> bool | None:
    """Record the answer (every field of :data:`ANSWER_FIELDS`) unless one is already there,
    with what it counts for.

    Returns None when one was there (nothing written); otherwise whether this answer filled
    the query's quota, and then the loaded assignment holds the values written.

    With the answer:

    - the query's ``answered_count`` goes up, and the project's full-pair count when this
      answer fills the query's quota; the query's row lock (PostgreSQL) or the write lock
      (SQLite) makes exactly one answer the one that fills it;
    - ``term`` (the normalised rationale, cut to the vocabulary's 500 characters) counts one
      more use, unless it is empty (:func:`upsert_rationale`);
    - the assignment's annotator counts one answer, and, when the pair is now full, every
      annotator it was served to counts one full pair (:func:`count_annotator`: written at
      commit).

    On PostgreSQL all of it is one statement (:data:`_ANSWER_IN_ONE`, data-modifying CTEs),
    one round trip where it took five; SQLite has no ``UPDATE`` in a ``WITH``, and its round
    trips are calls into the library, so there it is the five statements.
    """
    params = {f"new_{name}": values[name] for name in ANSWER_FIELDS}
    params |= {"assignment_id": assignment.id, "query_id": assignment.query_id}
    if session.get_bind().dialect.name == "postgresql":
        params |= {
            "project_id": project_id,
            "shard": full_pair_shard(assignment.query_id),
            "term_id": uuid.uuid4(),
            "text": term,
            "now": now,
        }
        rows = _run(session, _ANSWER_IN_ONE, params).rows
        if not rows:
            return None
        filled = bool(rows[0][0])
        served_to = [annotator_id for _, annotator_id in rows] if filled else []
    else:
        if _run(session, _COMPLETE_RETURNING_ID, params).first() is None:
            return None
        answered, required = _run(session, _COUNT_ANSWER, params).one()
        filled = bool(answered == required > 0)
        if filled:
            _count_full_pairs(session, project_id, assignment.query_id, 1)
        if term:
            upsert_rationale(session, project_id, term, now)
        served_to = [row[0] for row in _run(session, _SERVED_TO, params).rows] if filled else []
    for name in ANSWER_FIELDS:  # what the row now holds (the UPDATE wrote every one)
        set_committed_value(assignment, name, values[name])
    by = assignment.annotator_id
    count_annotator(session, project_id, by, answered=1, served_full=int(by in served_to))
    for annotator_id in served_to:
        if annotator_id != by:
            count_annotator(session, project_id, annotator_id, served_full=1)
    return filled


def _count_annotator(insert: Callable[..., Any]) -> Any:
    names = ("answered", "served", "served_full")
    stmt = insert(AnnotatorCount).values(
        annotator_id=_ANNOTATOR_ID,
        project_id=_PROJECT_ID,
        **{name: sa.bindparam(name, type_=sa.Integer) for name in names},
    )
    return stmt.on_conflict_do_update(
        index_elements=[AnnotatorCount.annotator_id, AnnotatorCount.project_id],
        set_={name: getattr(AnnotatorCount, name) + getattr(stmt.excluded, name) for name in names},
    )


_COUNT_ANNOTATOR = {
    "postgresql": _count_annotator(postgresql.insert),
    "sqlite": _count_annotator(sqlite.insert),
}


def count_annotator(
    session: Session,
    project_id: uuid.UUID,
    annotator_id: uuid.UUID,
    *,
    answered: int = 0,
    served: int = 0,
    served_full: int = 0,
) -> None:
    """Add to the annotator's counts in the project (:class:`AnnotatorCount`, the row made
    when missing). The changes are written when the session commits (:func:`_write_counts`):
    last in the transaction, whatever comes after this call, in one order of rows for every
    transaction. Not for use inside a savepoint that may roll back alone."""
    if not (answered or served or served_full):
        return
    session.connection()  # the changes belong to the transaction, begun if it was not
    pending = session.info.setdefault(_PENDING_COUNTS, {})
    key = (annotator_id, project_id)
    was = pending.get(key, (0, 0, 0))
    pending[key] = (was[0] + answered, was[1] + served, was[2] + served_full)


_PENDING_COUNTS = "recouple.annotator_counts"  # session.info: (annotator, project) -> changes


@sa.event.listens_for(Session, "before_commit")
def _write_counts(session: Session) -> None:
    """The transaction's changes to annotators' counts, its last writes, the rows in order of
    (annotator id, project id): two transactions that change the same rows (answers filling
    pairs served to the same annotators) then take their row locks in the same order and
    cannot deadlock on PostgreSQL, and no count's lock is held while another lock is awaited."""
    pending = session.info.pop(_PENDING_COUNTS, None)
    if not pending:
        return
    statement = _COUNT_ANNOTATOR[session.get_bind().dialect.name]
    for (annotator_id, project_id), (answered, served, full) in sorted(pending.items()):
        if answered or served or full:
            params = {
                "annotator_id": annotator_id,
                "project_id": project_id,
                "answered": answered,
                "served": served,
                "served_full": full,
            }
            # On PostgreSQL in the COMMIT's own query (a round trip fewer), in this order.
            if not with_commit(session.connection(), statement, params):
                _run(session, statement, params)


@sa.event.listens_for(Session, "after_transaction_end")
def _forget_counts(session: Session, transaction: SessionTransaction) -> None:
    # The session's transaction ended without its commit (rolled back, or the session
    # closed): its changes go with it. A savepoint's end keeps them (see count_annotator).
    if transaction.parent is None:
        session.info.pop(_PENDING_COUNTS, None)


_SERVED_TO = select(Annotation.annotator_id).where(Annotation.query_id == _QUERY_ID)


def count_served_to(
    session: Session,
    project_id: uuid.UUID,
    query_id: uuid.UUID,
    *,
    served: int = 0,
    served_full: int = 0,
) -> None:
    """Add ``served`` and ``served_full`` to the counts of every annotator the query was
    served to (:func:`count_annotator`)."""
    if not (served or served_full):
        return
    for (annotator_id,) in _run(session, _SERVED_TO, {"query_id": query_id}).rows:
        count_annotator(session, project_id, annotator_id, served=served, served_full=served_full)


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
    _run(session, _UPSERT_RATIONALE[dialect], params)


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


_SEGMENT_PAIR = Loader(
    Segment,
    select(*columns_of(Segment)).where(
        Segment.id.in_([sa.bindparam(k, type_=Segment.id.type) for k in ("a", "b")])
    ),
)
_QUERY_BY_ID = ByKey(Query)


def segments_by_id(session: Session, ids: Sequence[uuid.UUID]) -> dict[uuid.UUID, Segment]:
    """Segments keyed by id (a pair's two, the serving path's case, run prepared)."""
    if len(ids) == 2:
        found = _SEGMENT_PAIR.all(session, {"a": ids[0], "b": ids[1]})
    else:
        found = list(session.scalars(_SEGMENTS, {"ids": list(ids)}))
    return {s.id: s for s in found}


def query_by_id(session: Session, query_id: uuid.UUID) -> Query:
    """The query with this id, which must exist (``Session.get_one``)."""
    query = _QUERY_BY_ID.get(session, query_id)
    if query is None:
        raise sa.exc.NoResultFound(f"no query {query_id}")
    return query


def _in_project(project_id: uuid.UUID | sa.BindParameter[uuid.UUID]) -> sa.ColumnElement[bool]:
    """The annotation's query belongs to the project: one primary-key lookup per annotation."""
    return sa.exists(
        select(Query.id).where(Query.id == Annotation.query_id, Query.project_id == project_id)
    )


def _progress_columns() -> list[sa.ScalarSelect[Any]]:
    """:func:`annotator_progress` as one statement's columns: the caller's counts
    (:class:`AnnotatorCount`: answered, served pairs that ask for labels, those of them filled
    by answers), the leases it holds, the project's two counts, and the pairs closed by live
    leases, never served to the caller."""
    in_project = sa.and_(Query.id == Annotation.query_id, Query.project_id == _PROJECT_ID)
    mine = sa.and_(
        AnnotatorCount.annotator_id == _ANNOTATOR_ID, AnnotatorCount.project_id == _PROJECT_ID
    )
    counts = [
        select(column).where(mine).scalar_subquery()
        for column in (AnnotatorCount.answered, AnnotatorCount.served, AnnotatorCount.served_full)
    ]
    # Through ix_annotations_unanswered: the caller's unanswered leases, not its answers.
    holding = (
        select(func.count())
        .select_from(Annotation)
        .where(
            Annotation.annotator_id == _ANNOTATOR_ID,
            Annotation.choice.is_(None),
            Annotation.lease_until > _NOW,
            _in_project(_PROJECT_ID),
        )
        .scalar_subquery()
    )
    # The pairs of the project that answers have not filled, with the live leases (read through
    # the index on the leases' end) that fill the rest of their quota.
    short = (
        select(Query.required_annotations - Query.answered_count)
        .where(
            in_project,
            Query.required_annotations > 0,
            Query.answered_count < Query.required_annotations,
        )
        .scalar_subquery()
    )
    # Grouped by an expression of the query id, not the column: SQLite's planner otherwise
    # read every annotation in query-id order (ix_annotations_query_id) to group them without a
    # sort, instead of the few live leases through ix_annotations_lease_until.
    lease_query = func.coalesce(Annotation.query_id, Annotation.query_id)
    leases = (
        select(lease_query.label("query_id"))
        .where(Annotation.lease_until > _NOW, Annotation.choice.is_(None))
        .group_by(lease_query)
        .having(func.count() >= func.max(short))
        .subquery("live_leases")
    )
    served_to_me = select(Annotation.id).where(
        Annotation.query_id == leases.c.query_id, Annotation.annotator_id == _ANNOTATOR_ID
    )
    by_leases = select(func.count()).select_from(leases).where(~sa.exists(served_to_me))
    of_project = Project.id == _PROJECT_ID
    return [
        counts[0],
        holding,
        counts[1],
        counts[2],
        select(Project.labelled_pair_count).where(of_project).scalar_subquery(),
        select(func.coalesce(func.sum(FullPairCount.pairs), 0))
        .where(FullPairCount.project_id == _PROJECT_ID)
        .scalar_subquery(),
        by_leases.scalar_subquery(),
    ]


_PROGRESS = select(*_progress_columns())
# A lease's progress and its two served segments, one round trip: each segment's row carries
# the progress columns (evaluated once, uncorrelated to it).
_PROGRESS_AND_SEGMENTS = Loader(
    Segment,
    select(*columns_of(Segment), *_progress_columns()).where(
        Segment.id.in_([sa.bindparam(k, type_=Segment.id.type) for k in ("a", "b")])
    ),
)


def annotator_progress(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, now: datetime
) -> tuple[int, int]:
    """(queries the annotator answered, queries open to it: held by it or with room left).

    Open = the project's pairs that ask for labels (``Project.labelled_pair_count``) less those
    closed to this annotator: ever served to it (its :class:`AnnotatorCount`), filled by
    answers (the sum of :class:`FullPairCount`'s shards, less those already counted as served),
    or filled by answers and live leases (read from the live leases through
    ``ix_annotations_lease_until``).
    The cost follows the leases held now, not the queue's size, the project's answers or the
    caller's (it read all of them until the counts were kept: 2.3 ms at 600 answers each).
    Gold pairs and repeats ask for no label of their own, so they are neither counted nor
    closed.
    """
    params = {"project_id": project_id, "annotator_id": annotator_id, "now": now}
    return _progress(session, project_id, annotator_id, _run(session, _PROGRESS, params).one())


def progress_and_segments(
    session: Session,
    project_id: uuid.UUID,
    annotator_id: uuid.UUID,
    now: datetime,
    segment_ids: tuple[uuid.UUID, uuid.UUID],
) -> tuple[tuple[int, int], dict[uuid.UUID, Segment]]:
    """:func:`annotator_progress` and :func:`segments_by_id` of a pair's two, in one
    statement."""
    a, b = segment_ids
    params = {"project_id": project_id, "annotator_id": annotator_id, "now": now, "a": a, "b": b}
    rows = _PROGRESS_AND_SEGMENTS.rows(session, params)
    if not rows:
        raise sa.exc.NoResultFound(f"no segments {a}, {b}")
    progress = _progress(session, project_id, annotator_id, rows[0][1:])
    return progress, {row[0].id: row[0] for row in rows}


def _progress(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, row: Sequence[Any]
) -> tuple[int, int]:
    """:func:`annotator_progress` from its statement's columns."""
    answered, holding, served, served_full, labelled, full, by_leases = (int(v or 0) for v in row)
    # This transaction's own changes to the counts, written only when it commits.
    mine = session.info.get(_PENDING_COUNTS, {}).get((annotator_id, project_id), (0, 0, 0))
    answered, served, served_full = answered + mine[0], served + mine[1], served_full + mine[2]
    # Closed to the caller: served to it, filled by answers, or filled by answers and leases.
    closed = served + (full - served_full) + by_leases
    return answered, holding + labelled - closed


def query_count(session: Session, project_id: uuid.UUID) -> int:
    """How many queries the project has."""
    return int(session.scalar(select(func.count()).where(Query.project_id == project_id)) or 0)
