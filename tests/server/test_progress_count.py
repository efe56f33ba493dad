"""An annotator's "open" count, kept without counting the queue, against the count done slowly."""

from __future__ import annotations

import random
import uuid
from datetime import datetime
from typing import Any

import pytest
import sqlalchemy as sa
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from server.annotation import repository as repo
from server.config import Settings
from server.db.base import utcnow
from server.db.models import Annotation, Annotator, AnnotatorCount, FullPairCount, Query
from tests.server.conftest import alembic_config
from tests.server.factories import (
    auth,
    create_annotator_token,
    labelling_setup,
    make_pairs,
    next_query,
)


def _open_by_scanning(session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID) -> int:
    """The definition, one correlated count per query: held by the annotator, or never served
    to it with fewer active assignments (answered, or leased and unexpired) than it asks for."""
    now = utcnow()
    active = sa.or_(Annotation.choice.is_not(None), Annotation.lease_until > now)
    held = sa.select(sa.func.count()).where(Annotation.query_id == Query.id, active)
    mine = sa.select(Annotation.id).where(
        Annotation.query_id == Query.id, Annotation.annotator_id == annotator_id
    )
    room = session.scalar(
        sa.select(sa.func.count()).where(
            Query.project_id == project_id,
            ~sa.exists(mine),
            held.scalar_subquery() < Query.required_annotations,
        )
    )
    holding = _count_mine(
        session,
        project_id,
        annotator_id,
        Annotation.choice.is_(None),
        Annotation.lease_until > now,
    )
    return int(room or 0) + holding


def _answered_by_scanning(session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID) -> int:
    """The annotator's answers in the project, counted."""
    return _count_mine(session, project_id, annotator_id, Annotation.choice.is_not(None))


def _count_mine(
    session: Session, project_id: uuid.UUID, annotator_id: uuid.UUID, *where: sa.ColumnElement[bool]
) -> int:
    """The annotator's annotations in the project that meet ``where``, counted."""
    count = (
        sa.select(sa.func.count())
        .select_from(Annotation)
        .join(Query, Query.id == Annotation.query_id)
        .where(Query.project_id == project_id, Annotation.annotator_id == annotator_id, *where)
    )
    return int(session.scalar(count) or 0)


def _answer(client: TestClient, token: str, query_id: str, choice: str) -> None:
    resp = client.post(
        f"/api/v1/queries/{query_id}/annotation", json={"choice": choice}, headers=auth(token)
    )
    assert resp.status_code == 201, resp.text


def _expire_one(app: FastAPI, rng: random.Random, now: datetime) -> None:
    with app.state.sessionmaker() as session, session.begin():
        leased = session.scalars(
            sa.select(Annotation).where(Annotation.choice.is_(None), Annotation.lease_until > now)
        ).all()
        if leased:
            row = leased[rng.randrange(len(leased))]
            row.lease_until = row.shown_at


def test_open_count_matches_the_queue_scan_through_leases_answers_expiry_and_checks(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, first = labelling_setup(client, app, n_traj=4, n_pairs=8)
    make_pairs(client, admin, project_id, 6, seed=3, required_annotations=2, priority=1)
    tokens = [first, create_annotator_token(client, admin, project_id, name="second")]
    tokens.append(create_annotator_token(client, admin, project_id, name="third"))
    with app.state.sessionmaker() as session:
        ids = [str(q) for q in session.scalars(sa.select(Query.id).order_by(Query.id).limit(3))]
        some, example = ids[:2], ids[2]
        names = dict(session.execute(sa.select(Annotator.name, Annotator.id)).all())
    for query_id in some:  # regular pairs marked gold keep asking for labels
        resp = client.post(
            f"/api/v1/projects/{project_id}/gold-pairs",
            json={"query_id": query_id, "answer": "a"},
            headers=auth(admin),
        )
        assert resp.status_code == 201, resp.text
    settings = {"gold_rate": 0.2, "repeat_rate": 0.3}
    resp = client.put(
        f"/api/v1/projects/{project_id}/quality-settings", json=settings, headers=auth(admin)
    )
    assert resp.status_code == 200, resp.text
    rng = random.Random(0)
    checked = 0
    for step in range(60):
        i = rng.randrange(len(tokens))
        resp = client.post(
            f"/api/v1/projects/{project_id}/queries/next", json={}, headers=auth(tokens[i])
        )
        assert resp.status_code == 200, resp.text
        body = resp.json()
        name = ["ann", "second", "third"][i]
        with app.state.sessionmaker() as session:
            expected = _open_by_scanning(session, uuid.UUID(project_id), names[name])
            answers = _answered_by_scanning(session, uuid.UUID(project_id), names[name])
        assert body["progress"]["open"] == expected, (step, name)
        assert body["progress"]["answered"] == answers, (step, name)
        checked += 1
        query = body["query"]
        if query is not None and rng.random() < 0.7:
            resp = client.post(
                f"/api/v1/queries/{query['query_id']}/annotation",
                json={"choice": rng.choice(["left", "right", "equal"])},
                headers=auth(tokens[i]),
            )
            assert resp.status_code == 201, resp.text
        if rng.random() < 0.2:
            _expire_one(app, rng, utcnow())
        if step in (10, 40):  # a guideline example leaves the queue, then comes back
            items = [{"query_id": example, "answer": "a", "rationale": "closer"}]
            resp = client.put(
                f"/api/v1/projects/{project_id}/examples",
                json={"items": items if step == 10 else []},
                headers=auth(admin),
            )
            assert resp.status_code == 200, resp.text
    assert checked == 60


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgres"], indirect=True)  # SQLite: no statistics
def test_a_large_pair_creation_refreshes_postgresql_statistics(
    client: TestClient, app: FastAPI
) -> None:
    """Without it the planner sorts the whole queue on each lease until autovacuum analyses."""
    admin, project_id, _ = labelling_setup(client, app, n_traj=10, n_pairs=1)
    stats = sa.text(
        "SELECT relname, last_analyze FROM pg_stat_user_tables"
        " WHERE relname IN ('queries', 'trajectories') AND schemaname = current_schema()"
    )
    with app.state.engine.connect() as conn:
        before = dict(conn.execute(stats).all())
    make_pairs(client, admin, project_id, 1200, seed=2)
    with app.state.engine.connect() as conn:
        after = dict(conn.execute(stats).all())
    assert set(after) == {"queries", "trajectories"}
    assert all(after[t] is not None and after[t] != before.get(t) for t in after)


def _full_by_scanning(session: Session, project_id: uuid.UUID) -> int:
    """Pairs asking for labels whose answers fill their quota, counted from the annotations."""
    answered = sa.select(sa.func.count()).where(
        Annotation.query_id == Query.id, Annotation.choice.is_not(None)
    )
    return int(
        session.scalar(
            sa.select(sa.func.count()).where(
                Query.project_id == project_id,
                Query.required_annotations > 0,
                answered.scalar_subquery() >= Query.required_annotations,
            )
        )
        or 0
    )


def test_answered_pairs_that_change_quota_keep_the_counts(client: TestClient, app: FastAPI) -> None:
    """A filled pair marked gold, made an example and given back: the project's count of filled
    pairs and another annotator's open count follow it."""
    admin, project_id, first = labelling_setup(client, app, n_traj=4, n_pairs=5)
    second = create_annotator_token(client, admin, project_id, name="second")
    pid = uuid.UUID(project_id)
    resp = client.put(
        f"/api/v1/projects/{project_id}/quality-settings",
        json={"gold_rate": 0, "repeat_rate": 0},
        headers=auth(admin),
    )
    assert resp.status_code == 200, resp.text
    answered = []
    for _ in range(2):
        query = next_query(client, first, project_id)["query"]
        _answer(client, first, query["query_id"], "left")
        answered.append(query["query_id"])

    def check(full: int) -> None:
        with app.state.sessionmaker() as session:
            kept = session.scalar(
                sa.select(sa.func.sum(FullPairCount.pairs)).where(FullPairCount.project_id == pid)
            )
            assert kept == _full_by_scanning(session, pid) == full
            who = session.scalar(sa.select(Annotator.id).where(Annotator.name == "second"))
            assert who is not None
            expected = _open_by_scanning(session, pid, who)
        progress = client.get(f"/api/v1/projects/{project_id}/progress", headers=auth(second))
        assert progress.json()["open"] == expected

    check(2)
    resp = client.post(
        f"/api/v1/projects/{project_id}/gold-pairs",
        json={"query_id": answered[0], "answer": "a"},
        headers=auth(admin),
    )
    assert resp.status_code == 201, resp.text
    check(1)
    examples = f"/api/v1/projects/{project_id}/examples"
    items = [{"query_id": answered[1], "answer": "a", "rationale": "closer"}]
    assert client.put(examples, json={"items": items}, headers=auth(admin)).status_code == 200
    check(0)
    assert client.put(examples, json={"items": []}, headers=auth(admin)).status_code == 200
    check(1)


def _kept_counts(app: FastAPI) -> dict[tuple[uuid.UUID, uuid.UUID], tuple[int, int, int]]:
    columns = (AnnotatorCount.answered, AnnotatorCount.served, AnnotatorCount.served_full)
    with app.state.sessionmaker() as session:
        rows = session.execute(
            sa.select(AnnotatorCount.annotator_id, AnnotatorCount.project_id, *columns)
        ).all()
    return {(a, p): (x, y, z) for a, p, x, y, z in rows if (x, y, z) != (0, 0, 0)}


def test_the_kept_counts_are_the_migrations_count_from_the_annotations(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    """Leases, answers (some filling pairs that two annotators were served), expiries and
    filled pairs marked gold: the counts kept since are what migration 0011 counts from the
    annotations themselves."""
    admin, project_id, first = labelling_setup(client, app, n_traj=4, n_pairs=6)
    make_pairs(client, admin, project_id, 6, seed=3, required_annotations=2, priority=1)
    tokens = [first, create_annotator_token(client, admin, project_id, name="second")]
    rng, answered = random.Random(1), []
    for step in range(30):
        token = tokens[step % 2]
        query = next_query(client, token, project_id)["query"]
        if query is not None and rng.random() < 0.8:
            _answer(client, token, query["query_id"], "right")
            answered.append(query["query_id"])
        if rng.random() < 0.2:
            _expire_one(app, rng, utcnow())
    gold = f"/api/v1/projects/{project_id}/gold-pairs"
    for query_id in answered[:2]:
        resp = client.post(gold, json={"query_id": query_id, "answer": "b"}, headers=auth(admin))
        assert resp.status_code == 201, resp.text
    kept = _kept_counts(app)
    assert kept and any(served_full for _, _, served_full in kept.values())
    cfg = alembic_config(settings.resolved_database_url)
    command.downgrade(cfg, "0010")
    command.upgrade(cfg, "head")
    assert _kept_counts(app) == kept


def test_count_changes_are_written_at_commit_in_one_order_and_dropped_on_rollback(
    client: TestClient, app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Whatever order a transaction changes annotators' counts in, they are its last writes,
    in (annotator, project) order, so two transactions lock the rows in the same order."""
    admin, project_id, _ = labelling_setup(client, app)
    for name in ("b", "c"):
        create_annotator_token(client, admin, project_id, name=name)
    pid = uuid.UUID(project_id)
    with app.state.sessionmaker() as session:
        who = list(session.scalars(sa.select(Annotator.id).where(Annotator.project_id == pid)))
    assert len(who) == 3
    written: list[uuid.UUID] = []
    run = repo._run

    def spy(session: Session, statement: Any, params: dict[str, Any]) -> Any:
        if "served_full" in params:
            written.append(params["annotator_id"])
        return run(session, statement, params)

    queue = repo.with_commit

    def queued(conn: sa.Connection, statement: Any, params: dict[str, Any]) -> bool:
        sent = queue(conn, statement, params)  # PostgreSQL: in the COMMIT's query, in order
        if sent and "served_full" in params:
            written.append(params["annotator_id"])
        return sent

    monkeypatch.setattr(repo, "_run", spy)
    monkeypatch.setattr(repo, "with_commit", queued)
    with app.state.sessionmaker() as session:
        for i, annotator_id in enumerate(reversed(sorted(who))):
            repo.count_annotator(session, pid, annotator_id, served=i + 1)
        assert written == []  # nothing yet
        session.execute(sa.select(1))  # other work after the counts
        session.commit()
    assert written == sorted(who)
    with app.state.sessionmaker() as session:
        repo.count_annotator(session, pid, who[0], answered=5)
        session.rollback()
        session.commit()
    with app.state.sessionmaker() as session:
        kept = dict(
            session.execute(
                sa.select(AnnotatorCount.annotator_id, AnnotatorCount.answered).where(
                    AnnotatorCount.project_id == pid
                )
            ).all()
        )
    assert set(kept) == set(who) and not any(kept.values())  # the rolled back 5 is gone
