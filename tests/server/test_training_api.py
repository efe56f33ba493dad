"""Training-run API: queue (sent after commit), read progress, settings; registry routes."""

from __future__ import annotations

import uuid
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.annotation.active import answered_segments
from server.config import Settings
from server.db.models import Annotation, Choice, Query, Segment
from server.db.training_models import ProjectTraining
from server.registry.service import EVALUATE_MODEL
from server.training.service import TRAIN_REWARD_MODEL
from tests.server.factories import admin_token, auth, create_annotator_token, create_project
from tests.worker.conftest import hashing_only
from tests.worker.factories import TINY_CONFIG, labelled_project
from worker.celery_app import EVALUATE_MODEL as WORKER_EVALUATE
from worker.celery_app import TRAIN_REWARD_MODEL as WORKER_TASK_NAME
from worker.jobs.training import JobContext, run_training

RUN_BODY = {"config": TINY_CONFIG, "encoder": "hashing:16"}


def train(app: FastAPI, run_id: str, data_dir: Path) -> None:
    """What the worker does with the run (the plain job, called directly)."""
    ctx = JobContext(data_dir=data_dir, load_encoder=hashing_only)
    run_training(app.state.sessionmaker, uuid.UUID(run_id), ctx)


def queue(client: TestClient, admin: str, project_id: str, **body: Any) -> dict[str, Any]:
    """POST a run; asserts 202."""
    resp = client.post(
        f"/api/v1/projects/{project_id}/training-runs",
        json={**RUN_BODY, **body},
        headers=auth(admin),
    )
    assert resp.status_code == 202, resp.text
    data: dict[str, Any] = resp.json()
    return data


def test_the_server_and_worker_agree_on_the_task_name() -> None:
    assert TRAIN_REWARD_MODEL == WORKER_TASK_NAME
    assert EVALUATE_MODEL == WORKER_EVALUATE


def test_a_run_is_queued_and_sent_after_commit(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    run = queue(client, admin, project["id"])
    assert run["status"] == "queued" and run["trigger"] == "manual" and run["attempts"] == 0
    assert (TRAIN_REWARD_MODEL, {"run_id": run["id"]}) in app.state.dispatcher.sent
    listed = client.get(f"/api/v1/projects/{project['id']}/training-runs", headers=auth(admin))
    assert [r["id"] for r in listed.json()["items"]] == [run["id"]]


def test_a_refused_request_sends_nothing(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}/training-runs"
    bad = client.post(url, json={"config": {"max_updates": 0}}, headers=auth(admin))
    assert bad.status_code == 422 and "max_updates" in bad.json()["detail"]
    unknown = client.post(url, json={"method": "nope"}, headers=auth(admin))
    assert unknown.status_code == 422 and unknown.json()["detail"].startswith("method:")
    extra = client.post(url, json={"config": {"colour": 1}}, headers=auth(admin))
    assert extra.status_code == 422 and "colour" in extra.json()["detail"]
    assert app.state.dispatcher.sent == []


def test_runs_need_an_admin_and_stay_in_their_project(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    annotator = create_annotator_token(client, admin, project["id"])
    url = f"/api/v1/projects/{project['id']}/training-runs"
    assert client.post(url, json={}, headers=auth(annotator)).status_code == 403
    assert client.post(url, json={}).status_code == 401
    missing = f"/api/v1/projects/{uuid.uuid4()}/training-runs"
    assert client.post(missing, json={}, headers=auth(admin)).status_code == 404
    assert (
        client.get(f"/api/v1/training-runs/{uuid.uuid4()}", headers=auth(admin)).status_code == 404
    )


def test_progress_snapshot_and_registry_through_the_api(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    admin = admin_token(app)
    seeded = labelled_project(app.state.sessionmaker, 40)
    pid = str(seeded.project_id)
    first, second = (
        queue(client, admin, pid),
        queue(client, admin, pid, config={**TINY_CONFIG, "seed": 1}),
    )
    train(app, first["id"], settings.data_dir)
    train(app, second["id"], settings.data_dir)
    run = client.get(f"/api/v1/training-runs/{first['id']}", headers=auth(admin)).json()
    assert run["status"] == "succeeded" and run["progress"]["update"] == 40
    assert (
        run["label_snapshot"]["count"] == 40 and len(run["label_snapshot"]["annotation_ids"]) == 40
    )
    models = client.get(f"/api/v1/projects/{pid}/models", headers=auth(admin)).json()
    assert [m["version"] for m in models["items"]] == [2, 1] and models["total"] == 2
    active = models["active_version"]
    other = 2 if active == 1 else 1
    promoted = client.post(f"/api/v1/projects/{pid}/models/{other}/promote", headers=auth(admin))
    assert promoted.status_code == 200 and promoted.json()["active"] is True
    models = client.get(f"/api/v1/projects/{pid}/models", headers=auth(admin)).json()
    assert models["active_version"] == other
    back = client.post(f"/api/v1/projects/{pid}/models/rollback", headers=auth(admin))
    assert back.status_code == 200 and back.json()["version"] == active
    # Undo the remaining promotions: v2's automatic one (if it beat v1), then none is left.
    rollback = f"/api/v1/projects/{pid}/models/rollback"
    if active == 2:
        assert client.post(rollback, headers=auth(admin)).json()["version"] == 1
    assert client.post(rollback, headers=auth(admin)).status_code == 409
    missing = client.post(f"/api/v1/projects/{pid}/models/9/promote", headers=auth(admin))
    assert missing.status_code == 404 and missing.json()["detail"].startswith("version:")


def test_training_settings_round_trip(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}/training-settings"
    assert client.get(url, headers=auth(admin)).json()["train_every"] is None
    body = {"train_every": 25, "auto_promote": False, "defaults": {"method": "recouple-ic"}}
    assert client.put(url, json=body, headers=auth(admin)).status_code == 200
    read = client.get(url, headers=auth(admin)).json()
    assert read["train_every"] == 25 and read["auto_promote"] is False
    assert read["defaults"]["method"] == "recouple-ic"
    with app.state.sessionmaker() as session:  # label-triggered runs read it in this form
        row = session.get_one(ProjectTraining, uuid.UUID(project["id"]))
        assert row.default_config["config"] == {"method": "recouple-ic"}
    bad = client.put(url, json={"train_every": 0}, headers=auth(admin))
    assert bad.status_code == 422 and "train_every" in bad.json()["detail"]


def test_an_evaluation_is_queued_by_name(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    admin = admin_token(app)
    pid = str(labelled_project(app.state.sessionmaker, 20).project_id)
    train(app, queue(client, admin, pid)["id"], settings.data_dir)
    resp = client.post(f"/api/v1/projects/{pid}/models/1/evaluate", headers=auth(admin))
    assert resp.status_code == 202, resp.text
    assert (
        "recouple.evaluate_model",
        {"version_id": resp.json()["id"]},
    ) in app.state.dispatcher.sent


def test_refill_settings_round_trip_and_refuse_bad_values(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}/training-settings"
    assert client.get(url, headers=auth(admin)).json()["refill_pairs"] == 0
    body = {"sampler": "reason-gap", "refill_pairs": 5, "defaults": {"ensemble_size": 3}}
    assert client.put(url, json=body, headers=auth(admin)).status_code == 200
    read = client.get(url, headers=auth(admin)).json()
    assert (read["sampler"], read["refill_pairs"]) == ("reason-gap", 5)
    assert read["defaults"]["ensemble_size"] == 3
    with app.state.sessionmaker() as session:  # stored in the run's config, as runs have it
        row = session.get_one(ProjectTraining, uuid.UUID(project["id"]))
        assert row.default_config["config"] == {"ensemble_size": 3} and row.sampler == "reason-gap"
    for bad, field in (
        ({"sampler": "nope"}, "sampler"),
        ({"refill_pairs": -1}, "refill_pairs"),
        ({"defaults": {"ensemble_size": 17}}, "ensemble_size"),
        ({"defaults": {"config": {"ensemble_size": 2}}}, "config"),
    ):
        resp = client.put(url, json=bad, headers=auth(admin))
        assert resp.status_code == 422 and field in resp.json()["detail"], (bad, resp.json())


def test_active_pairs_come_from_the_active_ensemble(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    admin = admin_token(app)
    pid = str(labelled_project(app.state.sessionmaker, 30).project_id)
    url = f"/api/v1/projects/{pid}/queries"
    body = {"n_pairs": 4, "sampler": "disagreement", "seed": 1}
    before = client.post(url, json=body, headers=auth(admin))
    assert before.status_code == 201, before.text  # no model yet: uniform pairs, named so
    assert {q["sampler"] for q in before.json()["items"]} == {"uniform"}
    train(app, queue(client, admin, pid, ensemble_size=2)["id"], settings.data_dir)
    after = client.post(url, json=body, headers=auth(admin))
    assert after.status_code == 201, after.text
    items = after.json()["items"]
    assert len(items) == 4 and {q["sampler"] for q in items} == {"disagreement"}
    scores = [q["acquisition_score"] for q in items]
    assert all(s is not None and s >= 0 for s in scores) and scores == sorted(scores, reverse=True)
    unknown = client.post(url, json={**body, "sampler": "nope"}, headers=auth(admin))
    assert unknown.status_code == 422 and "sampler" in unknown.json()["detail"]


@pytest.mark.parametrize("sampler", ["tie-aware-disagreement", "tie-margin-disagreement"])
def test_tie_aware_pairs_read_the_projects_ties(
    client: TestClient, app: FastAPI, settings: Settings, sampler: str
) -> None:
    admin = admin_token(app)
    pid = str(labelled_project(app.state.sessionmaker, 30).project_id)
    train(app, queue(client, admin, pid, ensemble_size=2)["id"], settings.data_dir)
    url = f"/api/v1/projects/{pid}/queries"

    def made(sampler: str) -> list[tuple[str, str, float]]:
        resp = client.post(
            url, json={"n_pairs": 4, "sampler": sampler, "seed": 3}, headers=auth(admin)
        )
        assert resp.status_code == 201, resp.text
        items = resp.json()["items"]
        assert {q["sampler"] for q in items} == {sampler}
        return [
            (q["segment_a"]["start"], q["segment_b"]["start"], q["acquisition_score"])
            for q in items
        ]

    # No answer is "equal": the same pool gives the same pairs and scores as disagreement.
    assert made(sampler) == made("disagreement")
    queries = sa.select(Query.id).where(Query.project_id == uuid.UUID(pid))
    with app.state.sessionmaker.begin() as session:  # every answer "equal": every pair a tie
        session.execute(
            sa.update(Annotation)
            .where(Annotation.query_id.in_(queries))
            .where(Annotation.choice.is_not(None))
            .values(choice=Choice.EQUAL)
        )
    assert [score for _, _, score in made(sampler)] == [0.0] * 4
    with app.state.sessionmaker.begin() as session:  # the newest answer first, and a cap
        pairs, ties = answered_segments(session, uuid.UUID(pid))
        assert len(pairs) == 30 and all(ties)
        latest = session.scalars(
            sa.select(Annotation).where(Annotation.query_id.in_(queries)).limit(1)
        ).one()
        latest.answered_at += timedelta(days=1)
        latest.choice = Choice.LEFT
        session.flush()
        (newest,), (tie,) = answered_segments(session, uuid.UUID(pid), limit=1)
        seg = session.get_one(Segment, session.get_one(Query, latest.query_id).segment_a_id)
        assert (newest.a.trajectory_id, newest.a.start) == (seg.trajectory_id, seg.start)
        assert tie is False
