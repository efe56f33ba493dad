"""Serving queries and recording answers."""

from __future__ import annotations

import json
import random
import uuid
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from server.annotation import repository as repo
from server.annotation import service
from server.annotation.service import PAIR_CHUNK
from server.db import session as db_session
from server.db.base import Base, utcnow
from server.db.models import (
    Annotation,
    Annotator,
    PresentedOrder,
    Project,
    Query,
    Role,
    Segment,
)
from server.db.session import READ_ONLY, unit_of_work
from tests.server.factories import (
    admin_token,
    auth,
    create_annotator_token,
    create_project,
    labelling_setup,
    make_pairs,
    next_query,
    trajectory_json,
    upload,
)


def _submit(
    client: TestClient, token: str, query_id: str, **body: object
) -> tuple[int, dict[str, Any]]:
    resp = client.post(
        f"/api/v1/queries/{query_id}/annotation",
        json={"choice": "left", **body},
        headers=auth(token),
    )
    return resp.status_code, resp.json()


def test_next_query_is_leased_with_sides_and_never_repeated(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    seen = []
    for _ in range(3):
        body = next_query(client, token, project_id)
        query = body["query"]
        assert query["task_text"] == "push the puck to the goal"
        assert query["left"]["steps"] == query["right"]["steps"] == 6
        assert query["left"]["video_url"].endswith("/video")
        assert query["query_id"] not in seen
        seen.append(query["query_id"])
        status, _ = _submit(client, token, query["query_id"])
        assert status == 201
    done = next_query(client, token, project_id)
    assert done["query"] is None and done["reason"] == "no open queries"
    assert done["progress"] == {"answered": 3, "open": 0}


def test_outstanding_query_is_resumed_unless_excluded(client: TestClient, app: FastAPI) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    first = next_query(client, token, project_id)["query"]
    again = next_query(client, token, project_id)["query"]
    assert again["query_id"] == first["query_id"]
    assert again["left"] == first["left"]
    other = next_query(client, token, project_id, exclude=[first["query_id"]])["query"]
    assert other["query_id"] != first["query_id"]


def test_sides_are_randomised_and_recorded(client: TestClient, app: FastAPI) -> None:
    admin, project_id, _ = labelling_setup(client, app, n_pairs=1, required_annotations=30)
    for i in range(12):
        token = create_annotator_token(client, admin, project_id, name=f"a{i}")
        query = next_query(client, token, project_id)["query"]
        assert query is not None
    with app.state.sessionmaker() as session:
        orders = set(session.scalars(sa.select(Annotation.presented_order)))
    assert orders == {PresentedOrder.AB, PresentedOrder.BA}


def test_required_annotations_bound_how_many_annotators_get_a_query(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, first = labelling_setup(client, app, n_pairs=1, required_annotations=2)
    second = create_annotator_token(client, admin, project_id, name="second")
    third = create_annotator_token(client, admin, project_id, name="third")
    assert next_query(client, first, project_id)["query"] is not None
    assert next_query(client, second, project_id)["query"] is not None
    assert next_query(client, third, project_id)["query"] is None


def test_submit_is_idempotent_with_a_key_and_refuses_a_second_answer(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    query_id = next_query(client, token, project_id)["query"]["query_id"]
    body = {"choice": "right", "rationale": "  faster   and smoother ", "idempotency_key": "k1"}
    status, first = _submit(client, token, query_id, **body)
    assert status == 201 and first["rationale"] == "faster and smoother"
    status, replay = _submit(client, token, query_id, **body)
    assert status == 200 and replay["id"] == first["id"] and replay["choice"] == "right"
    status, err = _submit(client, token, query_id, choice="left", idempotency_key="k2")
    assert status == 409 and err["error"] == "conflict" and "already answered" in err["detail"]
    status, err = _submit(client, token, query_id, **{**body, "choice": "left"})
    assert status == 409
    with app.state.sessionmaker() as session:
        rows = session.scalars(sa.select(Annotation).where(Annotation.choice.is_not(None))).all()
    assert [(r.choice, r.rationale) for r in rows] == [("right", "faster and smoother")]


def test_key_reused_for_another_query_is_a_conflict(client: TestClient, app: FastAPI) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    q1 = next_query(client, token, project_id)["query"]["query_id"]
    q2 = next_query(client, token, project_id, exclude=[q1])["query"]["query_id"]
    assert _submit(client, token, q1, idempotency_key="same")[0] == 201
    status, err = _submit(client, token, q2, idempotency_key="same")
    assert status == 409 and err["detail"].startswith("idempotency_key")


def test_submit_errors_name_the_problem(client: TestClient, app: FastAPI) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=2)
    query_id = next_query(client, token, project_id)["query"]["query_id"]
    status, err = _submit(client, token, query_id, choice="up")
    assert status == 422 and err["error"] == "invalid_input" and err["detail"].startswith("choice")
    status, err = _submit(client, token, "not-a-uuid")
    assert status == 422 and "query_id" in err["detail"]
    status, err = _submit(client, token, "00000000-0000-0000-0000-000000000000")
    assert status == 404 and err["detail"].startswith("query_id")
    other = create_annotator_token(client, admin, project_id, name="other")
    status, err = _submit(client, other, query_id)
    assert status == 404 and "not served to you" in err["detail"]


def test_rationale_vocabulary_autocompletes(client: TestClient, app: FastAPI) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    texts = ["avoids the wall", "Avoids the wall", "faster", "avoids the wall"]
    exclude: list[str] = []
    for text in texts[:3]:
        query_id = next_query(client, token, project_id, exclude)["query"]["query_id"]
        exclude.append(query_id)
        assert _submit(client, token, query_id, rationale=text)[0] == 201
    resp = client.get(
        f"/api/v1/projects/{project_id}/rationales", params={"prefix": "avo"}, headers=auth(token)
    )
    assert resp.status_code == 200
    assert sorted(i["text"] for i in resp.json()["items"]) == ["Avoids the wall", "avoids the wall"]


def test_shown_time_reports_when_the_page_really_showed_it(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    query_id = next_query(client, token, project_id)["query"]["query_id"]
    status, first = _submit(client, token, query_id, seconds_on_screen=0.0)
    assert status == 201
    assert first["shown_at"] == first["answered_at"]
    q2 = next_query(client, token, project_id)["query"]["query_id"]
    status, second = _submit(client, token, q2, seconds_on_screen=10_000)
    assert status == 201 and second["shown_at"] < second["answered_at"]  # never before the lease
    status, err = _submit(client, token, q2, seconds_on_screen=-1)
    assert status == 422 and err["detail"].startswith("seconds_on_screen")


def test_an_expired_lease_frees_the_query_and_progress_counts_held_ones(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, first = labelling_setup(client, app, n_pairs=1)
    second = create_annotator_token(client, admin, project_id, name="second")
    held = next_query(client, first, project_id)
    assert held["progress"] == {"answered": 0, "open": 1}
    assert next_query(client, second, project_id)["query"] is None
    with app.state.sessionmaker() as session, session.begin():
        row = session.scalars(sa.select(Annotation)).one()
        row.lease_until = row.shown_at
    taken = next_query(client, second, project_id)["query"]
    assert taken["query_id"] == held["query"]["query_id"]
    assert next_query(client, first, project_id)["query"] is None  # never served twice


def test_annotators_only_reach_their_own_project(client: TestClient, app: FastAPI) -> None:
    _, _, token = labelling_setup(client, app, n_pairs=1)
    _, other_project, other = labelling_setup(client, app, n_pairs=1)
    resp = client.post(
        f"/api/v1/projects/{other_project}/queries/next", json={}, headers=auth(token)
    )
    assert resp.status_code == 404 and resp.json()["detail"].startswith("project_id")
    query_id = next_query(client, other, other_project)["query"]["query_id"]
    status, _ = _submit(client, token, query_id)
    assert status == 404


def test_many_pairs_are_written_in_chunks_that_leave_the_lock_between(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_traj=10, n_pairs=1)  # 2415 pairs
    commits: list[sa.Connection] = []

    def count(connection: sa.Connection) -> None:
        if not connection.get_execution_options().get(READ_ONLY):
            commits.append(connection)  # a write transaction

    sa.event.listen(app.state.engine, "commit", count)
    try:
        pairs = make_pairs(client, admin, project_id, 2 * PAIR_CHUNK + 1, seed=1)
    finally:
        sa.event.remove(app.state.engine, "commit", count)
    assert len(pairs) == 2 * PAIR_CHUNK + 1 and len(commits) == 3
    ids = {uuid.UUID(p[side]["id"]) for p in pairs for side in ("segment_a", "segment_b")}
    with app.state.sessionmaker() as session:
        assert _count(session, Query) == 2 * PAIR_CHUNK + 2  # with the setup's pair
        segments = _count(session, Segment)
        assert _count(session, Segment, Segment.id.in_(ids)) == len(ids)
    make_pairs(client, admin, project_id, 2 * PAIR_CHUNK + 1, seed=1)  # the same segments
    with app.state.sessionmaker() as session:
        assert _count(session, Segment) == segments
    assert next_query(client, token, project_id)["query"] is not None


def _count(session: Session, model: type[Base], *where: sa.ColumnElement[bool]) -> int:
    return session.execute(sa.select(sa.func.count()).select_from(model).where(*where)).scalar_one()


def _answer_all(
    client: TestClient, token: str, project_id: str, rationales: list[str]
) -> list[str]:
    exclude: list[str] = []
    for text in rationales:
        query_id = next_query(client, token, project_id, exclude)["query"]["query_id"]
        exclude.append(query_id)
        assert _submit(client, token, query_id, rationale=text)[0] == 201
    return exclude


def test_suggestions_that_start_with_the_prefix_come_first(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=4)
    _answer_all(client, token, project_id, ["slow but avoids it", "slow but avoids it", "avoids"])
    resp = client.get(
        f"/api/v1/projects/{project_id}/rationales", params={"prefix": "avo"}, headers=auth(token)
    )
    assert [i["text"] for i in resp.json()["items"]] == ["avoids", "slow but avoids it"]


def test_progress_counts_without_leasing(client: TestClient, app: FastAPI) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    _answer_all(client, token, project_id, ["one"])
    next_query(client, token, project_id)  # held, not answered: still open
    for _ in range(2):
        resp = client.get(f"/api/v1/projects/{project_id}/progress", headers=auth(token))
        assert resp.status_code == 200 and resp.json() == {"answered": 1, "open": 2}


def _revise(client: TestClient, token: str, query_id: str, **body: object) -> Any:
    return client.put(
        f"/api/v1/queries/{query_id}/annotation",
        json={"choice": "left", **body},
        headers=auth(token),
    )


def test_an_answer_is_revised_with_its_history_kept(client: TestClient, app: FastAPI) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=3)
    [query_id] = _answer_all(client, token, project_id, ["faster"])
    resp = _revise(client, token, query_id, choice="right", rationale=" smoother ")
    assert resp.status_code == 200 and resp.json()["choice"] == "right"
    assert resp.json()["rationale"] == "smoother"
    assert _revise(client, token, query_id, choice="right", rationale="smoother").status_code == 200
    rows = client.get(
        f"/api/v1/projects/{project_id}/export", params={"format": "jsonl"}, headers=auth(admin)
    ).text.splitlines()
    [row] = [json.loads(line) for line in rows]
    assert row["choice"] == "right" and row["rationale"] == "smoother"
    assert [(r["choice"], r["rationale"]) for r in row["revisions"]] == [("left", "faster")]
    resp = client.get(f"/api/v1/projects/{project_id}/rationales", headers=auth(token))
    assert resp.json()["items"] == [{"text": "smoother", "uses": 1}]  # "faster" is no longer used


def test_revising_needs_an_answer_a_lease_or_the_last_answer(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=3)
    held = next_query(client, token, project_id)["query"]["query_id"]
    resp = _revise(client, token, held)
    assert resp.status_code == 409 and "not answered yet" in resp.json()["detail"]
    other = create_annotator_token(client, admin, project_id, name="other")
    assert _revise(client, other, held).status_code == 404
    assert _revise(client, token, held, choice="up").json()["detail"].startswith("choice")
    first, second = _answer_all(client, token, project_id, ["a", "b"])
    with app.state.sessionmaker.begin() as session:
        session.execute(sa.update(Annotation).values(lease_until=sa.func.now()))
    resp = _revise(client, token, first, choice="right")
    assert resp.status_code == 409 and "lease has ended" in resp.json()["detail"]
    assert _revise(client, token, second, choice="right").status_code == 200


def test_a_suggestion_prefix_with_nul_is_refused_naming_it(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=1)
    url = f"/api/v1/projects/{project_id}/rationales"
    resp = client.get(url, params={"prefix": "a\x00b"}, headers=auth(token))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("prefix"), resp.text
    assert client.get(url, params={"prefix": "a b"}, headers=auth(token)).status_code == 200


def test_a_revised_reason_with_nul_is_refused(client: TestClient, app: FastAPI) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=1)
    query_id = next_query(client, token, project_id)["query"]["query_id"]
    body = {"choice": "left", "rationale": "ok"}
    url = f"/api/v1/queries/{query_id}/annotation"
    assert client.post(url, json=body, headers=auth(token)).status_code == 201
    resp = _revise(client, token, query_id, rationale="a\x00b")
    assert resp.status_code == 422 and "rationale" in resp.json()["detail"], resp.text


def test_a_seed_draws_the_same_pairs_from_the_same_data_in_any_project(
    client: TestClient, app: FastAPI
) -> None:
    admin = admin_token(app)
    rng = np.random.default_rng(4)
    trajs = [trajectory_json(rng) for _ in range(5)]
    drawn = []
    for order in (trajs, trajs[::-1]):  # uploaded in another order: other ids, other times
        project = create_project(client, admin)
        ids = upload(client, admin, project["id"], order)
        by_id = {i: json.dumps(t["obs"]) for i, t in zip(ids, order, strict=True)}
        pairs = make_pairs(client, admin, project["id"], 6, seed=9)
        drawn.append(
            [
                tuple(
                    (by_id[p[s]["trajectory_id"]], p[s]["start"], p[s]["end"])
                    for s in ("segment_a", "segment_b")
                )
                for p in pairs
            ]
        )
    assert drawn[0] == drawn[1]


def test_a_lease_commits_without_waiting_for_the_disk_and_an_answer_waits(
    client: TestClient, app: FastAPI, database_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On SQLite every commit skips SQLite's own fsync (``synchronous`` NORMAL); the answer's
    unit of work syncs the write-ahead log before the response, the lease's does not
    (``WalSync``; unit_of_work's docstring). PostgreSQL commits the lease with
    ``synchronous_commit`` off, set in the COMMIT's own query, and the answer durably."""
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    levels: list[object] = []
    sqlite = database_url.startswith("sqlite")
    synced: list[str] = []
    real, real_driver = db_session._fsync, db_session._on_driver
    ends: list[str] = []  # PostgreSQL: each write transaction's commit, as the driver ran it

    def spy(path: str, *, fallback: str) -> None:
        synced.append(path)
        real(path, fallback=fallback)

    def driver(connection: sa.Connection, sql: str) -> None:
        ends.append(sql)
        real_driver(connection, sql)

    def record(connection: sa.Connection) -> None:  # after the service's own commit event
        if connection.get_execution_options().get(READ_ONLY):
            return
        if sqlite:
            levels.append(connection.exec_driver_sql("PRAGMA synchronous").scalar_one())
        elif db_session._dbapi(connection).info.transaction_status == 2:  # in a transaction
            ends.append("COMMIT")  # still open: the driver's own commit follows

    monkeypatch.setattr(db_session, "_fsync", spy)
    monkeypatch.setattr(db_session, "_on_driver", driver)
    sa.event.listen(app.state.engine, "commit", record)
    try:
        query = next_query(client, token, project_id)["query"]
        lease_levels, lease_syncs, lease_ends = list(levels), list(synced), list(ends)
        status, _ = _submit(client, token, query["query_id"], rationale="bigger")
        answer_levels, answer_ends = levels[len(lease_levels) :], ends[len(lease_ends) :]
    finally:
        sa.event.remove(app.state.engine, "commit", record)
    assert status == 201
    if sqlite:
        assert (lease_levels, answer_levels) == ([1], [1])  # NORMAL
        assert lease_syncs == []
        database = Path(str(app.state.engine.url.database)).name
        assert [Path(p).name for p in synced] == [database + "-wal"]
        return
    # PostgreSQL: the lease without waiting for its WAL flush, the answer durably; each
    # with its annotator's counts in the COMMIT's query (db_session.with_commit)
    ((lease_end,), (answer_end,)) = lease_ends, answer_ends
    assert lease_end.startswith("INSERT INTO annotator_counts ")
    assert lease_end.endswith("; SET LOCAL synchronous_commit TO OFF; COMMIT")
    assert answer_end.startswith("INSERT INTO annotator_counts ")
    assert answer_end.endswith("; COMMIT") and "synchronous_commit" not in answer_end
    with app.state.engine.connect() as connection:
        assert connection.exec_driver_sql("SHOW synchronous_commit").scalar_one() == "on"
        answered = connection.exec_driver_sql(  # the lease committed: its answer is stored
            "SELECT count(*) FROM annotations WHERE choice IS NOT NULL"
        ).scalar_one()
    assert answered == 1 and synced == []


def test_a_lease_is_inserted_only_while_its_query_needs_the_annotator(
    client: TestClient, app: FastAPI
) -> None:
    """The serving path's insert re-checks the quota and "never served to you" in the same
    statement (``repository.insert_assignment(if_room=True)``): what a lease committed after
    the candidate scan changes. Unexpired leases and answers count; expired leases do not."""
    admin, project_id, first = labelling_setup(
        client, app, n_traj=2, n_pairs=1, required_annotations=3
    )
    for name in ("b", "c", "d"):
        create_annotator_token(client, admin, project_id, name=name)
    query_id = uuid.UUID(next_query(client, first, project_id)["query"]["query_id"])
    pid = uuid.UUID(project_id)
    now = utcnow()

    def lease(session: Session, who: Annotator, at: datetime) -> Annotation | None:
        values = {"presented_order": PresentedOrder.AB, "shown_at": at}
        return repo.insert_assignment(
            session,
            if_room=True,
            query_id=query_id,
            annotator_id=who.id,
            lease_until=at + timedelta(minutes=5),
            **values,
        )

    with unit_of_work(app.state.sessionmaker, app.state.dispatcher) as session:
        found = session.scalars(sa.select(Annotator).where(Annotator.project_id == pid))
        people = {a.name: a for a in found}
        holder = people["ann"]  # labelling_setup's annotator
        assert lease(session, holder, now) is None  # served to it already
        assert lease(session, people["b"], now) is not None
        assert lease(session, people["c"], now) is not None
        assert lease(session, people["d"], now) is None  # three active: the quota is full
        later = now + timedelta(hours=1)  # every lease expired: room again
        assert lease(session, people["d"], later) is not None
        assert lease(session, holder, later) is None  # still served to it once
    with app.state.sessionmaker() as session:
        held = session.scalars(sa.select(Annotation).where(Annotation.query_id == query_id))
        assert sorted(a.annotator_id == holder.id for a in held) == [False, False, False, True]


def test_a_new_leases_object_holds_what_its_row_holds(client: TestClient, app: FastAPI) -> None:
    """The lease is inserted by one Core statement and its object attached without a flush
    (``repository.insert_assignment``): every column must match a fresh read of the row, and
    the session has nothing left to write."""
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    next_query(client, token, project_id)
    factory, jobs = app.state.sessionmaker, app.state.dispatcher
    with unit_of_work(factory, jobs) as session:
        caller = session.scalars(sa.select(Annotator).where(Annotator.role == Role.ANNOTATOR)).one()
        project = session.get_one(Project, uuid.UUID(project_id))
        lease = service.next_query(
            session, project, caller, [], utcnow(), timedelta(minutes=5), random.Random(0)
        )
        assert lease is not None and lease.choice is None
        assert not (session.new or session.dirty)
        columns = [c.key for c in sa.inspect(Annotation).column_attrs]
        held = {c: getattr(lease, c) for c in columns}
        lease_id = lease.id
    with unit_of_work(factory, jobs, read_only=True) as session:
        row = session.get_one(Annotation, lease_id)
        assert {c: getattr(row, c) for c in columns} == held
