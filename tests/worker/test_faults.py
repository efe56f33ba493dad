"""Faults with real workers: SIGKILL mid-training, duplicate deliveries, the broker down."""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from server.db.session import make_engine, make_sessionmaker
from server.db.training_models import ModelVersion
from server.training.service import TRAIN_REWARD_MODEL
from tests.server.factories import admin_token, auth, labelling_setup, next_query
from tests.worker.factories import TINY_CONFIG, labelled_project
from tests.worker.live import celery_worker, free_port, kill, redis_server, wait_for, worker_env
from tests.worker.stack import Stack, api_app, migrated_database
from worker.jobs.snapshot import count_labels

pytestmark = pytest.mark.slow

LONG_RUN = {
    "config": {**TINY_CONFIG, "max_updates": 3000, "eval_every": 25},
    "encoder": "hashing:16",
}


def read_run(client: TestClient, admin: str, run_id: str) -> dict[str, Any]:
    """GET the run."""
    run: dict[str, Any] = client.get(f"/api/v1/training-runs/{run_id}", headers=auth(admin)).json()
    return run


def versions(factory: sessionmaker[Session]) -> int:
    with factory() as session:
        return int(session.scalar(sa.select(sa.func.count()).select_from(ModelVersion)) or 0)


def test_a_killed_worker_is_replaced_and_duplicates_train_nothing_twice(
    stack: Stack, tmp_path: Path
) -> None:
    app = api_app(stack)
    factory = make_sessionmaker(make_engine(stack.database_url))
    project = labelled_project(factory, 40).project_id
    with factory() as session:
        labels = count_labels(session, project)
    env = worker_env(stack.database_url, stack.data_dir, stack.broker_url, stack.queue)
    log = tmp_path / "worker.log"
    with TestClient(app) as client:
        admin = admin_token(app)
        run_id = client.post(
            f"/api/v1/projects/{project}/training-runs", json=LONG_RUN, headers=auth(admin)
        ).json()["id"]
        with celery_worker(env, log) as first:
            wait_for(
                lambda: read_run(client, admin, run_id)["progress"].get("update") or None,
                120,
                "training to start",
                log,
            )
            kill(first)  # SIGKILL: no clean shutdown, no ack, the run is left "running"
        assert read_run(client, admin, run_id)["status"] == "running" and versions(factory) == 0
        with celery_worker(env, log), celery_worker(env, log):
            for _ in range(3):  # duplicate deliveries of the same run
                app.state.dispatcher.send(TRAIN_REWARD_MODEL, {"run_id": run_id})
            run = wait_for(lambda: _finished(client, admin, run_id), 240, "the retried run", log)
            time.sleep(2)  # let the duplicates reach the workers too
    assert run["status"] == "succeeded" and run["attempts"] == 2, run
    assert versions(factory) == 1
    with factory() as session:
        assert count_labels(session, project) == labels == run["label_snapshot"]["count"]
    model_dirs = [p.name for p in (stack.data_dir / "models" / str(project)).iterdir()]
    assert model_dirs == [run_id]  # no partial or temporary checkpoint left beside it


def test_training_requests_survive_the_broker_being_down(tmp_path: Path) -> None:
    port = free_port()
    with migrated_database(None, tmp_path) as url:
        stack = Stack(
            url, tmp_path / "data", f"redis://127.0.0.1:{port}/0", f"q-{uuid.uuid4().hex[:6]}"
        )
        app = api_app(stack)
        env = worker_env(stack.database_url, stack.data_dir, stack.broker_url, stack.queue)
        log = tmp_path / "worker.log"
        with TestClient(app) as client, celery_worker(env, log):
            admin, pid, annotator = labelling_setup(client, app, n_traj=3, n_pairs=12)
            answered = _answer(client, annotator, pid, 6)
            resp = client.post(
                f"/api/v1/projects/{pid}/training-runs",
                json={"config": TINY_CONFIG, "encoder": "hashing:16"},
                headers=auth(admin),
            )
            assert resp.status_code == 202  # committed although the send failed
            answered += _answer(client, annotator, pid, 6)  # labels keep coming in
            assert (
                answered == 12 and read_run(client, admin, resp.json()["id"])["status"] == "queued"
            )
            with redis_server(port):
                run = wait_for(
                    lambda: _finished(client, admin, resp.json()["id"]), 240, "the run", log
                )
    assert run["status"] == "succeeded", run
    assert run["label_snapshot"]["count"] == 12  # the labels given while the broker was down too


def _finished(client: TestClient, admin: str, run_id: str) -> dict[str, Any] | None:
    run = read_run(client, admin, run_id)
    return run if run["status"] in ("succeeded", "failed") else None


def _answer(client: TestClient, token: str, pid: str, n: int) -> int:
    done = 0
    for _ in range(n):
        query = next_query(client, token, pid)["query"]
        assert query is not None
        body = {"choice": "left", "rationale": "the puck gets closer to the goal"}
        resp = client.post(
            f"/api/v1/queries/{query['query_id']}/annotation", json=body, headers=auth(token)
        )
        assert resp.status_code == 201, resp.text
        done += 1
    return done
