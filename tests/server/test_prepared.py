"""Prepared statements and loaders (server.db.prepared): the ORM's objects and errors, faster."""

from __future__ import annotations

import uuid
from datetime import timedelta
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.annotation import repository as repo
from server.db.base import utcnow
from server.db.models import Annotation, Annotator, Project, Query, Role, Segment
from server.db.prepared import ByKey, Loader, Prepared, columns_of
from server.db.quality_models import ProjectQuality
from server.db.session import READ_ONLY
from server.errors import NotFound
from server.quality import checks
from server.quality import repository as quality_repo
from server.quality.checks import project_for_lease, read_settings
from tests.server.factories import auth, labelling_setup, next_query


def _labelled(client: TestClient, app: FastAPI) -> tuple[str, str]:
    """A project with one answered pair and a quality row: (project id, annotator token)."""
    admin, project_id, token = labelling_setup(client, app)
    served = next_query(client, token, project_id)["query"]
    answer = {"choice": "left", "rationale": "the cube is larger", "idempotency_key": "k1"}
    resp = client.post(
        f"/api/v1/queries/{served['query_id']}/annotation", json=answer, headers=auth(token)
    )
    assert resp.status_code == 201, resp.text
    body = {"gold_rate": 0.1, "repeat_rate": 0.0, "exclude_flagged": False}
    resp = client.put(
        f"/api/v1/projects/{project_id}/quality-settings", json=body, headers=auth(admin)
    )
    assert resp.status_code == 200, resp.text
    next_query(client, token, project_id)  # a second, unanswered lease
    return project_id, token


def _columns(obj: Any) -> dict[str, Any]:
    return {a.key: getattr(obj, a.key) for a in sa.inspect(type(obj)).column_attrs}


MODELS = [Annotator, Project, Query, Segment, Annotation, ProjectQuality]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_a_loaded_object_is_the_orms_in_every_column_and_clean(
    client: TestClient, app: FastAPI, model: type[Any]
) -> None:
    _labelled(client, app)
    factory = app.state.sessionmaker
    with factory() as session:
        keys = list(session.scalars(sa.select(*sa.inspect(model).primary_key)))
    assert keys
    loader = ByKey(model)
    for key in keys:
        with factory() as orm:  # one session at a time: each takes SQLite's writers' gate
            expected = _columns(orm.get_one(model, key))
        with factory() as fast:
            got = loader.get(fast, key)
            assert got is not None and type(got) is model
            assert _columns(got) == expected  # types too: UUIDs, enums, aware times
            state = sa.inspect(got)
            assert state.persistent and not state.modified and not fast.dirty and not fast.new
            assert got is fast.get(model, key)  # in the identity map, as the ORM's would be
            fast.flush()  # nothing to write


def test_a_missing_key_is_none(client: TestClient, app: FastAPI) -> None:
    with app.state.sessionmaker() as session:
        assert ByKey(Project).get(session, uuid.uuid4()) is None


def test_an_object_already_in_the_session_is_returned_with_its_changes(
    client: TestClient, app: FastAPI
) -> None:
    project_id, _ = _labelled(client, app)
    with app.state.sessionmaker() as session:
        project = session.get_one(Project, uuid.UUID(project_id))
        project.name = "changed, not flushed"
        assert ByKey(Project).get(session, project.id) is project
        loader = Loader(Project, sa.select(*columns_of(Project)))
        assert loader.all(session, {}) == [project]  # the same object, flushed first
        assert project.name == "changed, not flushed"


def test_a_loaded_object_with_unloaded_relationships_needs_no_statement(
    client: TestClient, app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A query's segments are relationships never loaded: the serving path's second read of
    the query it had just locked came from the identity map, not the database."""
    _labelled(client, app)
    loader = ByKey(Query)
    with app.state.sessionmaker() as session:
        key = session.scalars(sa.select(Query.id)).first()
        query = loader.get(session, key)
        assert query is not None and "segment_a" in sa.inspect(query).unloaded

        def refuse(*args: Any) -> None:
            raise AssertionError("a statement for an object already loaded")

        monkeypatch.setattr(loader, "first", refuse)
        assert loader.get(session, key) is query
        session.expire(query, ["priority"])  # an expired column is read again
        monkeypatch.undo()
        assert loader.get(session, key) is query and query.priority is not None


def test_pending_objects_are_flushed_before_a_load(client: TestClient, app: FastAPI) -> None:
    project_id, _ = _labelled(client, app)
    with app.state.sessionmaker() as session:
        new = Annotator(name="new", role=Role.ANNOTATOR, project_id=uuid.UUID(project_id))
        new.token_hash = uuid.uuid4().hex
        session.add(new)
        by_name = Loader(
            Annotator,
            sa.select(*columns_of(Annotator)).where(Annotator.name == sa.bindparam("name")),
        )
        assert by_name.all(session, {"name": "new"}) == [new]
        session.rollback()


def test_the_serving_statements_match_the_orms(client: TestClient, app: FastAPI) -> None:
    """The prepared lease statements select what their ORM forms (the ones with exclusions)
    select: the outstanding lease and the candidates."""
    project_id, _ = _labelled(client, app)
    now = utcnow()
    with app.state.sessionmaker() as session:
        (who,) = session.scalars(
            sa.select(Annotator).where(Annotator.project_id == uuid.UUID(project_id))
        )
        nobody = [uuid.uuid4()]  # an exclusion that excludes nothing: the ORM's statement
        pid = uuid.UUID(project_id)
        held = repo.outstanding_assignment(session, who.id, now, [])
        assert held is not None
        assert held is repo.outstanding_assignment(session, who.id, now, nobody)
        fast = repo.lock_candidates(session, pid, who.id, now, [], 10)
        assert fast and fast == repo.lock_candidates(session, pid, who.id, now, nobody, 10)
        later = now + timedelta(days=1)  # every lease expired
        assert repo.outstanding_assignment(session, who.id, later, []) is None


def test_driver_errors_are_sqlalchemys(client: TestClient, app: FastAPI) -> None:
    _labelled(client, app)
    insert = Prepared(
        sa.insert(Annotator).values(
            {c.name: sa.bindparam(c.name, type_=c.type) for c in Annotator.__table__.columns}
        )
    )
    with app.state.sessionmaker() as session:
        who = session.scalars(sa.select(Annotator)).first()
        assert who is not None
        values = {**_columns(who), "id": uuid.uuid4()}  # the same token hash: unique
        with pytest.raises(sa.exc.IntegrityError):
            insert.run(session.connection(), values)


def test_list_parameters_are_refused(client: TestClient, app: FastAPI) -> None:
    ids = sa.bindparam("ids", type_=Query.id.type, expanding=True)
    statement = Prepared(sa.select(Query.id).where(Query.id.in_(ids)))
    with app.state.sessionmaker() as session, pytest.raises(ValueError, match="ids"):
        statement.run(session.connection(), {"ids": []})


def test_rows_read_as_results(client: TestClient, app: FastAPI) -> None:
    _labelled(client, app)
    count = Prepared(sa.select(sa.func.count()).select_from(Annotation))
    many = Prepared(sa.select(Annotation.id))
    none = Prepared(sa.select(Annotation.id).where(sa.false()))
    with app.state.sessionmaker() as session:
        connection = session.connection()
        assert count.run(connection, {}).one() == (2,)
        with pytest.raises(sa.exc.MultipleResultsFound):
            many.run(connection, {}).one()
        with pytest.raises(sa.exc.NoResultFound):
            none.run(connection, {}).one()
        assert none.run(connection, {}).first() is None


def test_the_leases_first_read_gives_what_the_separate_reads_give(
    client: TestClient, app: FastAPI
) -> None:
    """``lease_start`` reads the caller, the project, its quality settings and the caller's
    outstanding assignment in one statement: each as its own read gives it (in a fresh
    session), the objects attached as the ORM's, None where missing."""
    project_id, _ = _labelled(client, app)  # quality settings stored, a lease outstanding
    _, bare_id, _ = labelling_setup(client, app)  # never set: the defaults
    now = utcnow()

    def factory() -> Any:  # read-only: two at once, on SQLite too
        return app.state.sessionmaker(execution_options={READ_ONLY: True})

    def separately(pid: uuid.UUID, who: uuid.UUID) -> tuple[Any, ...]:
        with factory() as session:
            caller = session.get(Annotator, who)
            project = session.get(Project, pid)
            held = repo.outstanding_assignment(session, who, now, [])
            return (
                caller and _columns(caller),
                project and _columns(project),
                read_settings(session, pid),
                held and _columns(held),
            )

    with factory() as session:
        admin = session.scalars(sa.select(Annotator).where(Annotator.role == Role.ADMIN)).first()
        own = session.scalars(
            sa.select(Annotator).where(Annotator.project_id == uuid.UUID(project_id))
        ).one()
        assert admin is not None
        ids = [(admin.id, admin.role, admin.project_id), (own.id, own.role, own.project_id)]
    held_by_someone = False
    for pid in (uuid.UUID(project_id), uuid.UUID(bare_id), uuid.uuid4()):
        for who, role, home in ids:
            with factory() as session:
                start = quality_repo.lease_start(session, pid, who, now)
                assert start.caller is not None
                assert start.caller is session.get(Annotator, who)  # attached: no new object
                assert not sa.inspect(start.caller).modified
                got = (
                    _columns(start.caller),
                    start.project and _columns(start.project),
                    checks._settings(start.quality),
                    start.outstanding and _columns(start.outstanding),
                )
                assert got == separately(pid, who)
                held_by_someone |= start.outstanding is not None
                if start.project is None or (role is not Role.ADMIN and home != pid):
                    with pytest.raises(NotFound, match="project_id"):
                        project_for_lease(start, pid, start.caller)
                else:
                    assert project_for_lease(start, pid, start.caller)[0] is start.project
                unread = quality_repo.lease_start(session, pid, who, now, outstanding=False)
                assert unread.outstanding is None and not unread.read_outstanding
                assert unread.project is start.project and unread.quality == start.quality
    assert held_by_someone  # _labelled left a lease outstanding
    with factory() as session:
        nobody = quality_repo.lease_start(session, uuid.UUID(project_id), uuid.uuid4(), now)
        assert nobody == quality_repo.LeaseStart(None, None, None, None, True)


def _columns(obj: Any) -> dict[str, Any]:
    """A loaded object's column values."""
    return {attr.key: getattr(obj, attr.key) for attr in sa.inspect(type(obj)).column_attrs}


def test_a_leases_progress_and_segments_read_together_as_apart(
    client: TestClient, app: FastAPI
) -> None:
    """``progress_and_segments``: the progress and the pair's two segments, one statement, as
    ``annotator_progress`` and ``segments_by_id`` give them."""
    project_id, _ = _labelled(client, app)
    pid, now = uuid.UUID(project_id), utcnow()
    with app.state.sessionmaker(execution_options={READ_ONLY: True}) as session:
        queries = session.scalars(sa.select(Query).where(Query.project_id == pid)).all()
        annotators = session.scalars(sa.select(Annotator)).all()
        assert len(queries) >= 2 and len(annotators) >= 2
        for query in queries:
            for who in annotators:
                ids = (query.segment_a_id, query.segment_b_id)
                progress, segments = repo.progress_and_segments(session, pid, who.id, now, ids)
                assert progress == repo.annotator_progress(session, pid, who.id, now)
                assert segments == repo.segments_by_id(session, list(ids))
                assert sorted(segments) == sorted(ids)
        with pytest.raises(sa.exc.NoResultFound):
            repo.progress_and_segments(session, pid, who.id, now, (uuid.uuid4(), uuid.uuid4()))


def test_an_answers_first_read_gives_the_caller_and_its_assignment_as_apart(
    client: TestClient, app: FastAPI
) -> None:
    """``caller_and_assignment``: the caller and ``assignment_in_project`` in one statement,
    for a query served to the caller, one that was not, and an unknown caller."""
    project_id, _ = _labelled(client, app)
    with app.state.sessionmaker(execution_options={READ_ONLY: True}) as session:
        pid = uuid.UUID(project_id)
        queries = session.scalars(sa.select(Query).where(Query.project_id == pid)).all()
        annotators = session.scalars(sa.select(Annotator)).all()
        found = 0
        for query in queries:
            for who in annotators:
                with app.state.sessionmaker(execution_options={READ_ONLY: True}) as fresh:
                    caller, served = repo.caller_and_assignment(fresh, query.id, who.id)
                    assert caller is fresh.get(Annotator, who.id) and caller is not None
                    apart = repo.assignment_in_project(session, query.id, who.id)
                    if apart is None:
                        assert served is None
                        continue
                    found += 1
                    assert served is not None and served[1] == apart[1] == pid
                    assert _columns(served[0]) == _columns(apart[0])
        assert found == 2  # _labelled's answer and its outstanding lease
        assert repo.caller_and_assignment(session, queries[0].id, uuid.uuid4()) == (None, None)
