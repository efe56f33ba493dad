"""The guidelines' example pairs (PUT/GET /projects/{id}/examples) and the revisable answers
(GET /projects/{id}/annotations/recent)."""

from __future__ import annotations

import uuid
from datetime import timedelta
from typing import Any

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.db.base import utcnow
from server.db.models import Annotation, GuidelineExample, Query, Segment
from server.quality.checks import REPEAT_GAP
from server.quality.repository import repeatable_answers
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


def _examples_url(project_id: str) -> str:
    return f"/api/v1/projects/{project_id}/examples"


def _put(client: TestClient, admin: str, project_id: str, items: list[dict[str, Any]]) -> Any:
    return client.put(_examples_url(project_id), json={"items": items}, headers=auth(admin))


def _setup(client: TestClient, app: FastAPI) -> tuple[str, str, str]:
    """(admin token, project id, annotator token): rendered trajectories, no pairs yet."""
    admin = admin_token(app)
    project_id = create_project(client, admin)["id"]
    rng = np.random.default_rng(0)
    upload(client, admin, project_id, [trajectory_json(rng) for _ in range(3)])
    return admin, project_id, create_annotator_token(client, admin, project_id)


def _required(app: FastAPI, query_id: str) -> int:
    with app.state.sessionmaker() as session:
        return session.get_one(Query, uuid.UUID(query_id)).required_annotations


def test_examples_are_set_read_in_order_and_leave_the_queue(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = _setup(client, app)
    first, second, third = (q["id"] for q in make_pairs(client, admin, project_id, 3))
    items = [
        {"query_id": second, "answer": "b", "rationale": "the puck reaches the goal"},
        {"query_id": first, "answer": "equal", "rationale": "both stop short"},
    ]
    resp = _put(client, admin, project_id, items)
    assert resp.status_code == 200, resp.text
    body = client.get(_examples_url(project_id), headers=auth(token)).json()  # annotators read
    assert body["total"] == 2
    assert [(i["query_id"], i["answer"], i["rationale"]) for i in body["items"]] == [
        (second, "b", "the puck reaches the goal"),
        (first, "equal", "both stop short"),
    ]
    with app.state.sessionmaker() as session:
        query = session.get_one(Query, uuid.UUID(second))
        a_traj = session.get_one(Segment, query.segment_a_id).trajectory_id
    shown = body["items"][0]
    assert shown["left"]["video_url"] == f"/api/v1/trajectories/{a_traj}/video"  # A on the left
    assert shown["left"]["steps"] == shown["right"]["steps"] > 0 and shown["fps"] > 0
    assert _required(app, first) == _required(app, second) == 0
    served = next_query(client, token, project_id)["query"]
    assert served["query_id"] == third  # examples are not questions any more
    assert _put(client, admin, project_id, items[:1]).status_code == 200
    assert _required(app, first) == 1  # no longer an example: back in the queue
    assert _put(client, admin, project_id, []).json() == {"items": [], "total": 0}
    assert _required(app, second) == 1


def test_bad_examples_are_refused_naming_the_field_and_nothing_is_written(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = _setup(client, app)
    own, gold = (q["id"] for q in make_pairs(client, admin, project_id, 2))
    other_project = create_project(client, admin)["id"]
    rng = np.random.default_rng(1)
    upload(client, admin, other_project, [trajectory_json(rng) for _ in range(2)])
    foreign = make_pairs(client, admin, other_project, 1)[0]["id"]
    gold_url = f"/api/v1/projects/{project_id}/gold-pairs"
    marked = client.post(gold_url, json={"query_id": gold, "answer": "a"}, headers=auth(admin))
    assert marked.status_code == 201
    good = {"query_id": own, "answer": "a", "rationale": "reaches the goal"}
    cases = [
        ({**good, "query_id": foreign}, "items.1.query_id: no query"),
        ({**good, "query_id": str(uuid.uuid4())}, "items.1.query_id: no query"),
        ({**good, "query_id": gold}, "items.1.query_id: a gold pair cannot be an example"),
        (good, "items.1.query_id: query"),  # listed twice
        ({**good, "answer": "left"}, "items.1.answer"),
        ({**good, "rationale": ""}, "items.1.rationale"),
        ({**good, "rationale": "a\x00b"}, "items.1.rationale"),
    ]
    for item, detail in cases:
        resp = _put(client, admin, project_id, [good, item])
        assert resp.status_code == 422 and resp.json()["detail"].startswith(detail), resp.text
        assert client.get(_examples_url(project_id), headers=auth(admin)).json()["total"] == 0
        assert _required(app, own) == 1  # the valid first item was not half-written
    too_many = _put(client, admin, project_id, [good] * 7)
    assert too_many.status_code == 422 and too_many.json()["detail"].startswith("items")
    assert _put(client, token, project_id, [good]).status_code == 403  # admins only


def test_an_example_cannot_become_gold_nor_share_a_gold_pairs_segments(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, _ = _setup(client, app)
    example = make_pairs(client, admin, project_id, 1)[0]["id"]
    item = {"query_id": example, "answer": "a", "rationale": "reaches the goal"}
    assert _put(client, admin, project_id, [item]).status_code == 200
    gold_url = f"/api/v1/projects/{project_id}/gold-pairs"
    resp = client.post(gold_url, json={"query_id": example, "answer": "a"}, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("query_id: an example")
    # A second query of the same two segments, swapped: gold on it would leak the answer too.
    with app.state.sessionmaker.begin() as session:
        shown = session.get_one(Query, uuid.UUID(example))
        twin = Query(
            project_id=shown.project_id,
            segment_a_id=shown.segment_b_id,
            segment_b_id=shown.segment_a_id,
            sampler="uniform",
            priority=0,
            required_annotations=1,
        )
        session.add(twin)
        session.flush()
        twin_id = str(twin.id)
    resp = client.post(gold_url, json={"query_id": twin_id, "answer": "b"}, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("query_id: an example")
    assert _put(client, admin, project_id, []).status_code == 200
    assert (
        client.post(
            gold_url, json={"query_id": twin_id, "answer": "b"}, headers=auth(admin)
        ).status_code
        == 201
    )
    resp = _put(client, admin, project_id, [item])  # now the twin is gold: refused the other way
    assert resp.status_code == 422 and "gold pair" in resp.json()["detail"], resp.text
    with app.state.sessionmaker() as session:
        assert session.query(GuidelineExample).count() == 0


def test_recent_answers_are_those_still_revisable_newest_first(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=4)
    url = f"/api/v1/projects/{project_id}/annotations/recent"
    assert client.get(url, headers=auth(token)).json() == {"items": []}
    answered = []
    for choice, reason in [("left", "closer"), ("right", ""), ("equal", "same")]:
        served = next_query(client, token, project_id)["query"]
        resp = client.post(
            f"/api/v1/queries/{served['query_id']}/annotation",
            json={"choice": choice, "rationale": reason},
            headers=auth(token),
        )
        assert resp.status_code == 201
        answered.append(served)
    next_query(client, token, project_id)  # a leased, unanswered pair is not listed
    items = client.get(url, headers=auth(token)).json()["items"]
    assert [i["query"]["query_id"] for i in items] == [q["query_id"] for q in answered[::-1]]
    assert [(i["choice"], i["rationale"]) for i in items] == [
        ("equal", "same"),
        ("right", ""),
        ("left", "closer"),
    ]
    assert items[2]["query"]["left"] == answered[0]["left"]  # the sides as they were shown
    assert all(i["revisable_until"] is not None for i in items)
    # Every lease ends: only the last answer stays revisable, and the others are refused.
    with app.state.sessionmaker.begin() as session:
        for row in session.query(Annotation).all():
            row.lease_until = utcnow() - timedelta(seconds=1)
    items = client.get(url, headers=auth(token)).json()["items"]
    assert [(i["query"]["query_id"], i["revisable_until"]) for i in items] == [
        (answered[2]["query_id"], None)
    ]
    first = answered[0]["query_id"]
    resp = client.put(
        f"/api/v1/queries/{first}/annotation", json={"choice": "right"}, headers=auth(token)
    )
    assert resp.status_code == 409 and "lease has ended" in resp.json()["detail"]
    other = create_annotator_token(client, admin, project_id, name="other")
    assert client.get(url, headers=auth(other)).json() == {"items": []}  # one's own only
    bad = client.get(f"{url}?limit=0", headers=auth(token))
    assert bad.status_code == 422 and bad.json()["detail"].startswith("limit")


def test_answers_to_an_example_are_never_repeated_as_a_check(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = _setup(client, app)
    make_pairs(client, admin, project_id, 8)
    answered = []
    for _ in range(7):
        served = next_query(client, token, project_id)["query"]
        resp = client.post(
            f"/api/v1/queries/{served['query_id']}/annotation",
            json={"choice": "left"},
            headers=auth(token),
        )
        assert resp.status_code == 201
        answered.append(served["query_id"])
    with app.state.sessionmaker() as session:
        annotator_id = session.query(Annotation.annotator_id).limit(1).scalar()
        pid = uuid.UUID(project_id)
        before = repeatable_answers(session, pid, annotator_id, REPEAT_GAP)
    item = {"query_id": answered[0], "answer": "a", "rationale": "reaches the goal"}
    assert _put(client, admin, project_id, [item]).status_code == 200
    with app.state.sessionmaker() as session:
        after = repeatable_answers(session, pid, annotator_id, REPEAT_GAP)
        example_answer = (
            session.query(Annotation.id)
            .filter(Annotation.query_id == uuid.UUID(answered[0]))
            .scalar()
        )
    assert example_answer in before and after == [a for a in before if a != example_answer]
