"""The quality report, settings and gold pairs through the API; checks in the queue."""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy.stats import binom

from server.db.models import Annotation, Annotator, PresentedOrder, Query, Segment, Trajectory
from server.db.quality_models import RepeatCheck
from server.db.session import READ_ONLY
from server.quality import repository as quality_repo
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


def _order(app: FastAPI, query_id: str, token_name: str) -> PresentedOrder:
    """How the query was presented to the annotator named ``token_name``."""
    with app.state.sessionmaker() as session:
        stmt = (
            sa.select(Annotation.presented_order)
            .join(Annotator, Annotator.id == Annotation.annotator_id)
            .where(Annotation.query_id == uuid.UUID(query_id), Annotator.name == token_name)
        )
        return session.scalars(stmt).one()


def _answer(client: TestClient, token: str, query_id: str, choice: str) -> None:
    resp = client.post(
        f"/api/v1/queries/{query_id}/annotation",
        json={"choice": choice, "rationale": "closer"},
        headers=auth(token),
    )
    assert resp.status_code == 201, resp.text


def _choice_for(prefers_a: bool, order: PresentedOrder) -> str:
    return "left" if prefers_a == (order is PresentedOrder.AB) else "right"


def test_report_alpha_on_a_known_table_oriented_by_a_and_b(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, x = labelling_setup(client, app, n_pairs=4, required_annotations=2)
    y = create_annotator_token(client, admin, project_id, name="y")
    # Whether (x, y) prefer A on each pair: the table of test_quality_metrics, alpha = 8/15.
    table = [(True, True), (True, True), (False, False), (True, False)]
    order: list[str] = []
    for token, name, column in ((x, "ann", 0), (y, "y", 1)):
        for _ in range(4):
            query_id = next_query(client, token, project_id)["query"]["query_id"]
            if column == 0:
                order.append(query_id)
            prefers_a = table[order.index(query_id)][column]
            _answer(client, token, query_id, _choice_for(prefers_a, _order(app, query_id, name)))
    resp = client.get(f"/api/v1/projects/{project_id}/quality", headers=auth(admin))
    assert resp.status_code == 200, resp.text
    report = resp.json()
    assert report["units"] == 4 and report["alpha"] == pytest.approx(8 / 15)
    assert {a["name"] for a in report["annotators"]} == {"ann", "y"}
    assert client.get(f"/api/v1/projects/{project_id}/quality", headers=auth(x)).status_code == 403


def _put_settings(client: TestClient, admin: str, project_id: str, **body: Any) -> Any:
    return client.put(
        f"/api/v1/projects/{project_id}/quality-settings", json=body, headers=auth(admin)
    )


def test_gold_and_repeats_are_served_at_their_rates_and_look_like_any_query(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_traj=6, n_pairs=150)
    with app.state.sessionmaker() as session:
        all_ids = [str(q) for q in session.scalars(sa.select(Query.id).order_by(Query.id))]
    gold_ids = set(all_ids[:50])
    for q in gold_ids:
        resp = client.post(
            f"/api/v1/projects/{project_id}/gold-pairs",
            json={"query_id": q, "answer": "a"},
            headers=auth(admin),
        )
        assert resp.status_code == 201, resp.text
    assert (
        _put_settings(client, admin, project_id, gold_rate=0.3, repeat_rate=0.3).status_code == 200
    )
    n = 100
    bodies = []
    for _ in range(n):
        body = next_query(client, token, project_id)["query"]
        bodies.append(body)
        _answer(client, token, body["query_id"], "left")
    served = [b["query_id"] for b in bodies]
    gold = sum(q in gold_ids for q in served)
    with app.state.sessionmaker() as session:
        repeats = session.scalars(sa.select(RepeatCheck)).all()
        originals = {r.query_id: session.get_one(Annotation, r.original_id) for r in repeats}
        for r in repeats:
            (again,) = session.scalars(
                sa.select(Annotation).where(Annotation.query_id == r.query_id)
            ).all()
            assert again.presented_order is not originals[r.query_id].presented_order
    repeat = sum(uuid.UUID(q) in originals for q in served)
    assert gold + repeat + sum(q in set(all_ids) - gold_ids for q in served) == n
    # Each serve is a check with probability 0.3 (repeats only after 5 answers): a count
    # outside the central 99.9% of its binomial means the rates are not honoured.
    assert binom.ppf(0.0005, n, 0.3) <= gold <= binom.ppf(0.9995, n, 0.3)
    assert binom.ppf(0.0005, n - 5, 0.3) <= repeat <= binom.ppf(0.9995, n - 5, 0.3)
    keys = {tuple(sorted(b)) for b in bodies}
    side_keys = {tuple(sorted(b[s])) for b in bodies for s in ("left", "right")}
    assert len(keys) == 1 and len(side_keys) == 1  # checks carry exactly the same fields
    assert not any("gold" in str(b) or "repeat" in str(b) for b in bodies)
    assert len(set(served)) == n  # a repeat comes under a fresh query id


def test_no_checks_are_served_at_rate_zero(client: TestClient, app: FastAPI) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=20)
    assert _put_settings(client, admin, project_id, gold_rate=0, repeat_rate=0).status_code == 200
    for _ in range(20):
        _answer(client, token, next_query(client, token, project_id)["query"]["query_id"], "left")
    with app.state.sessionmaker() as session:
        assert session.scalars(sa.select(RepeatCheck)).all() == []
    assert next_query(client, token, project_id)["query"] is None


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"gold_rate": 1.5}, "gold_rate"),
        ({"repeat_rate": -0.1}, "repeat_rate"),
        ({"gold_rate": 0.6}, "gold_rate"),
        ({"exclude_flagged": "maybe"}, "exclude_flagged"),
    ],
)
def test_bad_settings_get_422_naming_the_field(
    client: TestClient, app: FastAPI, body: dict[str, Any], field: str
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    resp = _put_settings(client, admin, project["id"], **body)
    assert resp.status_code == 422 and field in resp.json()["detail"], resp.text
    read = client.get(f"/api/v1/projects/{project['id']}/quality-settings", headers=auth(admin))
    assert read.json() == {"gold_rate": 0.05, "repeat_rate": 0.05, "exclude_flagged": False}


def test_a_gold_answer_for_another_projects_pair_is_refused(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, _ = labelling_setup(client, app, n_pairs=1)
    other = create_project(client, admin)
    query_id = make_pairs(client, admin, project_id, 1)[0]["id"]
    url = f"/api/v1/projects/{other['id']}/gold-pairs"
    resp = client.post(url, json={"query_id": query_id, "answer": "a"}, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("query_id"), resp.text
    resp = client.post(url, json={"query_id": query_id, "answer": "left"}, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("answer")
    assert client.get(url, headers=auth(admin)).json() == {"items": [], "total": 0}
    own = f"/api/v1/projects/{project_id}/gold-pairs"
    resp = client.post(own, json={"query_id": query_id, "answer": "b"}, headers=auth(admin))
    assert resp.status_code == 201 and resp.json()["source"] == "admin"
    assert client.get(own, headers=auth(admin)).json()["items"][0]["answer"] == "b"


def test_generated_gold_pairs_are_far_apart_in_return_and_labelled_by_it(
    client: TestClient, app: FastAPI
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}/gold-pairs/generate"
    rng = np.random.default_rng(0)
    plain = [trajectory_json(rng) for _ in range(2)]
    upload(client, admin, project["id"], plain)
    resp = client.post(url, json={"n_pairs": 3, "seed": 0}, headers=auth(admin))
    assert resp.status_code == 409 and resp.json()["detail"].startswith("project_id")
    rewarded = []
    for level in (-2.0, -1.0, 1.0, 2.0):
        traj = trajectory_json(rng)
        traj["meta"] = {"rewards": [level + 0.01 * t for t in range(12)]}
        rewarded.append(traj)
    upload(client, admin, project["id"], rewarded)
    resp = client.post(url, json={"n_pairs": 6, "seed": 0}, headers=auth(admin))
    assert resp.status_code == 201, resp.text
    items = resp.json()["items"]
    assert 0 < len(items) <= 6 and {i["source"] for i in items} == {"returns"}
    with app.state.sessionmaker() as session:
        for item in items:
            query = session.get_one(Query, uuid.UUID(item["query_id"]))
            ret_a, ret_b = (
                _segment_return(session, s) for s in (query.segment_a_id, query.segment_b_id)
            )
            assert abs(ret_a - ret_b) > 6  # a top-quarter window against a bottom-quarter one
            assert item["answer"] == ("a" if ret_a > ret_b else "b")
            assert query.required_annotations == 0
    assert {i["answer"] for i in items} == {"a", "b"}  # the better one is not always A
    override = {"query_id": items[0]["query_id"], "answer": "equal"}
    resp = client.post(
        f"/api/v1/projects/{project['id']}/gold-pairs", json=override, headers=auth(admin)
    )
    assert resp.json() == {**override, "source": "admin"}  # the admin's answer replaces it
    token = create_annotator_token(client, admin, project["id"])
    _put_settings(client, admin, project["id"], gold_rate=0, repeat_rate=0)
    assert next_query(client, token, project["id"])["query"] is None  # only served as checks


def _segment_return(session: Any, segment_id: uuid.UUID) -> float:
    segment = session.get_one(Segment, segment_id)
    meta = session.get_one(Trajectory, segment.trajectory_id).meta
    return float(sum(meta["rewards"][segment.start : segment.end]))


def test_a_repeat_is_drawn_from_the_answers_before_the_gap_in_a_window_of_the_pool(
    client: TestClient, app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``repeatable_answers``: of the annotator's answers newest first, those after its ``gap``
    most recent, at most ``REPEAT_POOL`` of them, labels only (no skips), oldest first; the
    same as a reference computed from every answer."""
    admin, project_id, token = labelling_setup(client, app, n_traj=8, n_pairs=24)
    body = {"gold_rate": 0.0, "repeat_rate": 0.0, "exclude_flagged": False}
    resp = client.put(
        f"/api/v1/projects/{project_id}/quality-settings", json=body, headers=auth(admin)
    )
    assert resp.status_code == 200, resp.text
    choices = ["left", "right", "skip", "equal", "both_bad"]
    for i in range(20):
        _answer(
            client,
            token,
            next_query(client, token, project_id)["query"]["query_id"],
            choices[i % len(choices)],
        )
    monkeypatch.setattr(quality_repo, "REPEAT_POOL", 8)
    with app.state.sessionmaker(execution_options={READ_ONLY: True}) as session:
        who = session.scalars(sa.select(Annotator).where(Annotator.role != "admin")).one()
        answers = session.scalars(
            sa.select(Annotation).where(
                Annotation.annotator_id == who.id, Annotation.answered_at.is_not(None)
            )
        ).all()
        assert len(answers) == 20
        newest_first = sorted(answers, key=lambda a: (a.answered_at, a.id), reverse=True)
        for gap in (0, 3, 15, 20):
            window = newest_first[gap : gap + 8]
            labelled = [a for a in window if a.choice in quality_repo.LABELLED]
            expected = [a.id for a in sorted(labelled, key=lambda a: (a.answered_at, a.id))]
            got = quality_repo.repeatable_answers(session, uuid.UUID(project_id), who.id, gap)
            assert got == expected
            assert gap == 20 or got  # a window with labels in it finds them
