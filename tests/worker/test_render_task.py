"""Renders in a real Celery worker subprocess: a posted trajectory's video, rendered once.

Embedded stack: SQLite database and the SQLite broker. Production stack: PostgreSQL and Redis.
The API sends its renders to the broker, as ``recouple serve`` does; the worker's task
``recouple.render_trajectory`` encodes the uploaded frames.
"""

from __future__ import annotations

import uuid
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from celery import Celery
from fastapi.testclient import TestClient

from server.db.base import utcnow
from server.db.models import RenderStatus, Trajectory
from server.db.session import make_engine
from server.jobs import RENDER_TRAJECTORY
from server.video import count_frames
from tests.server.factories import admin_token, auth, create_project, trajectory_json, upload
from tests.worker.live import celery_worker, free_port, redis_server, wait_for, worker_env
from tests.worker.stack import Stack, api_app, migrated_database

pytestmark = pytest.mark.slow

STEPS = 12


def _rendered(client: TestClient, admin: str, pid: str) -> dict[str, Any] | None:
    """The project's only trajectory once its render has finished, else None."""
    items = client.get(f"/api/v1/projects/{pid}/trajectories", headers=auth(admin)).json()
    (traj,) = items["items"]
    return traj if traj["render_status"] in ("ready", "failed") else None


def _render_again(stack: Stack, trajectory_id: str) -> str:
    """Send the render task once more, as a redelivery would, and return its outcome."""
    backend = f"db+sqlite:///{stack.data_dir / 'results.sqlite3'}"
    app = Celery("test-client", broker=stack.broker_url, backend=backend, set_as_current=False)
    app.conf.update(task_serializer="json", result_serializer="json", accept_content=["json"])
    kwargs = {"trajectory_id": trajectory_id}
    outcome: str = app.send_task(RENDER_TRAJECTORY, kwargs=kwargs, queue=stack.queue).get(60)
    return outcome


def _video_files(stack: Stack) -> list[Path]:
    return sorted((stack.data_dir / "videos").iterdir())


def test_a_posted_trajectory_is_rendered_by_the_worker_once(stack: Stack, tmp_path: Path) -> None:
    app = api_app(stack, renders_in_worker=True)
    log = tmp_path / "worker.log"
    env = worker_env(stack.database_url, stack.data_dir, stack.broker_url, stack.queue)
    with TestClient(app) as client, celery_worker(env, log):
        admin = admin_token(app)
        pid = create_project(client, admin)["id"]
        (tid,) = upload(client, admin, pid, [trajectory_json(np.random.default_rng(0))])
        traj = wait_for(lambda: _rendered(client, admin, pid), 120, "the render", log)
        assert traj["render_status"] == "ready", traj
        video = client.get(f"/api/v1/trajectories/{tid}/video", headers=auth(admin))
        assert video.status_code == 200 and video.headers["content-type"] == "video/mp4"
        (path,) = _video_files(stack)
        assert video.content == path.read_bytes() and count_frames(path) == STEPS
        first = path.stat()

        # The same message again (a redelivery): nothing is encoded.
        assert _render_again(stack, tid) == "up_to_date"
        # A worker lost between encoding and recording: the row is pending again, the file is
        # there; the next delivery records it without encoding a second time. (The send stamp
        # in the future keeps the relay from sending a message of its own meanwhile.)
        engine = make_engine(stack.database_url)
        with engine.begin() as conn:
            conn.execute(
                sa.update(Trajectory)
                .where(Trajectory.id == uuid.UUID(tid))
                .values(
                    render_status=RenderStatus.PENDING,
                    video_hash=None,
                    render_sent_at=utcnow() + timedelta(hours=1),
                )
            )
        engine.dispose()
        assert _render_again(stack, tid) == "reused"
        assert _rendered(client, admin, pid) == {**traj, "render_status": "ready"}
        assert client.get(f"/api/v1/trajectories/{tid}/video", headers=auth(admin)).content == (
            video.content
        )
    (same,) = _video_files(stack)  # no second file, no temporary file left
    assert (same.stat().st_ino, same.stat().st_mtime_ns) == (first.st_ino, first.st_mtime_ns)
    assert log.read_text().count(": 'rendered'") == 1  # one encode over every delivery


def test_renders_left_pending_by_a_broker_outage_are_resent_by_the_relay(tmp_path: Path) -> None:
    port = free_port()
    with migrated_database(None, tmp_path) as url:
        stack = Stack(
            url, tmp_path / "data", f"redis://127.0.0.1:{port}/0", f"q-{uuid.uuid4().hex[:6]}"
        )
        app = api_app(stack, renders_in_worker=True)
        env = worker_env(stack.database_url, stack.data_dir, stack.broker_url, stack.queue)
        log = tmp_path / "worker.log"
        with TestClient(app) as client, celery_worker(env, log):
            admin = admin_token(app)
            pid = create_project(client, admin)["id"]
            upload(client, admin, pid, [trajectory_json(np.random.default_rng(1))])  # send fails
            items = client.get(f"/api/v1/projects/{pid}/trajectories", headers=auth(admin))
            assert items.json()["items"][0]["render_status"] == "pending"
            with redis_server(port):
                traj = wait_for(lambda: _rendered(client, admin, pid), 120, "the render", log)
    assert traj["render_status"] == "ready", traj
    assert "'renders': 1" in log.read_text()  # sent by the relay, not by the upload
