"""Uploading trajectories (JSON and .npz), validation, rendering and video serving."""

from __future__ import annotations

import io
import json
import uuid
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.models import Trajectory
from server.rendering import video_path
from server.video import count_frames
from tests.server.conftest import build_app
from tests.server.factories import admin_token, auth, create_project, trajectory_json, upload


def _post(
    client: TestClient, token: str, project_id: str, trajectories: list[dict[str, Any]]
) -> Any:
    # json.dumps writes NaN/Infinity literals (as some clients do); httpx's json= refuses them.
    return client.post(
        f"/api/v1/projects/{project_id}/trajectories",
        content=json.dumps({"trajectories": trajectories}),
        headers={**auth(token), "content-type": "application/json"},
    )


def _count(app: FastAPI) -> int:
    with app.state.sessionmaker() as session:
        return int(session.scalar(sa.select(sa.func.count()).select_from(Trajectory)) or 0)


def test_json_upload_stores_renders_and_deduplicates(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    rng = np.random.default_rng(1)
    trajs = [trajectory_json(rng), trajectory_json(rng, frames=False)]
    resp = _post(client, admin, project["id"], trajs)
    assert resp.status_code == 201, resp.text
    created = resp.json()["created"]
    # The render is queued after commit: pending in the response, ready once the job ran.
    assert [t["render_status"] for t in created] == ["pending", "none"]
    assert created[0]["length"] == 12 and len(created[0]["content_hash"]) == 64
    again = _post(client, admin, project["id"], trajs[:1]).json()
    assert again["created"] == [] and again["duplicates"] == [created[0]["id"]]
    listed = client.get(
        f"/api/v1/projects/{project['id']}/trajectories", headers=auth(admin)
    ).json()
    assert [t["render_status"] for t in listed["items"]] == ["ready", "none"]


@pytest.mark.parametrize(
    ("mutate", "field", "message"),
    [
        (lambda t: t.update(obs=[[0.0] * 3] * 12), "trajectories[1].obs", "expected shape"),
        (lambda t: t.update(actions=[[0.0, 0.0]] * 11), "trajectories[1].actions", "(12, 2)"),
        (lambda t: t["obs"][3].__setitem__(1, float("nan")), "trajectories[1].obs", "NaN"),
        (lambda t: t["actions"][2].__setitem__(0, float("inf")), "trajectories[1].actions", "Inf"),
        (lambda t: t.update(obs=[[1, 2, 3, 4], [1, 2]] * 6), "trajectories[1].obs", "ragged"),
        (lambda t: t.update(obs=[["a"] * 4] * 12), "trajectories[1].obs", "numbers"),
        (
            lambda t: t.update(obs=t["obs"][:3], actions=t["actions"][:3]),
            "trajectories[1].obs",
            "segment length",
        ),
        (lambda t: t.update(states=[[0.0]] * 12), "trajectories[1].states", "no simulator"),
        (lambda t: t.update(frames=[[[[300, 0, 0]]]] * 12), "trajectories[1].frames", "0..255"),
        (lambda t: t.update(frames=t["frames"][:5]), "trajectories[1].frames", "5 frames"),
        (lambda t: t.update(extra=1), "trajectories[1]", "unknown field `extra`"),
        (lambda t: t.update(source="a\x00b"), "trajectories[1].source", "NUL"),
        (lambda t: t["obs"][0].__setitem__(0, True), "trajectories[1].obs", "numbers"),
    ],
)
def test_bad_uploads_are_refused_and_nothing_is_written(
    client: TestClient, app: FastAPI, mutate: Any, field: str, message: str
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    rng = np.random.default_rng(2)
    good, bad = trajectory_json(rng), trajectory_json(rng)
    mutate(bad)
    resp = _post(client, admin, project["id"], [good, bad])
    assert resp.status_code == 422, resp.text
    body = resp.json()
    assert (
        body["error"] == "invalid_input" and field in body["detail"] and message in body["detail"]
    )
    assert _count(app) == 0


def test_npz_upload_and_its_errors(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    rng = np.random.default_rng(3)

    def npz(**arrays: np.ndarray) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]
        return buf.getvalue()

    good = npz(
        obs=rng.normal(size=(10, 4)),
        actions=rng.normal(size=(10, 2)),
        frames=rng.integers(0, 255, (10, 32, 32, 3), dtype=np.uint8),
    )
    url = f"/api/v1/projects/{project['id']}/trajectories"
    resp = client.post(
        url, files=[("files", ("a.npz", good))], data={"source": "lab"}, headers=auth(admin)
    )
    assert resp.status_code == 201, resp.text
    assert resp.json()["created"][0]["source"] == "lab"
    broken = [
        (b"not a zip", "not a readable .npz"),
        (npz(obs=np.zeros((10, 4)), actions=np.zeros((10, 2)), extra=np.zeros(1)), "unknown key"),
        (npz(obs=np.zeros((10, 4))), "files[0] (b.npz).actions: field required"),
        (npz(obs=np.array([[None] * 4] * 10, dtype=object), actions=np.zeros((10, 2))), "npz"),
    ]
    for data, message in broken:
        resp = client.post(url, files=[("files", ("b.npz", data))], headers=auth(admin))
        assert resp.status_code == 422 and message in resp.json()["detail"], resp.json()
    assert _count(app) == 1


def test_upload_size_limit_is_configurable(clean_db: str, tmp_path: Any) -> None:
    settings = Settings(database_url=clean_db, data_dir=tmp_path, max_upload_bytes=2000)
    app = build_app(settings)
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin)
        rng = np.random.default_rng(4)
        resp = _post(client, admin, project["id"], [trajectory_json(rng)])
        assert resp.status_code == 413 and resp.json()["error"] == "payload_too_large"
        chunks = iter([b'{"trajectories": [', b" " * 3000, b"]}"])
        resp = client.post(
            f"/api/v1/projects/{project['id']}/trajectories",
            content=chunks,
            headers={**auth(admin), "content-type": "application/json"},
        )
        assert resp.status_code == 413
        assert _count(app) == 0


def test_video_is_h264_served_with_range_requests(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    (traj_id,) = upload(client, admin, project["id"], [trajectory_json(np.random.default_rng(5))])
    with app.state.sessionmaker() as session:
        video_hash = session.get_one(Trajectory, uuid.UUID(traj_id)).video_hash
    assert video_hash is not None and count_frames(video_path(settings, video_hash)) == 12
    url = f"/api/v1/trajectories/{traj_id}/video"
    assert client.get(url).status_code == 401
    full = client.get(url, headers=auth(admin))
    assert full.status_code == 200 and full.headers["content-type"] == "video/mp4"
    assert full.headers["accept-ranges"] == "bytes" and b"avc1" in full.content
    part = client.get(url, headers={**auth(admin), "Range": "bytes=10-99"})
    assert part.status_code == 206 and part.content == full.content[10:100]
    assert part.headers["content-range"] == f"bytes 10-99/{len(full.content)}"


def test_reads_do_not_wait_for_a_writer(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    (traj_id,) = upload(client, admin, project["id"], [trajectory_json(np.random.default_rng(6))])
    with app.state.sessionmaker() as writer:
        writer.connection()  # holds the write transaction (SQLite: the write lock) open
        resp = client.get(f"/api/v1/trajectories/{traj_id}/video", headers=auth(admin))
        assert resp.status_code == 200
        stats = client.get(f"/api/v1/projects/{project['id']}/stats", headers=auth(admin))
        assert stats.status_code == 200 and stats.json()["trajectories"] == {"ready": 1}


def test_render_jobs_are_sent_only_after_commit(client: TestClient, app: FastAPI) -> None:
    dispatcher = app.state.dispatcher
    admin = admin_token(app)
    project = create_project(client, admin)
    rng = np.random.default_rng(7)
    bad = trajectory_json(rng)
    bad["actions"] = bad["actions"][:-1]
    assert _post(client, admin, project["id"], [trajectory_json(rng), bad]).status_code == 422
    assert dispatcher.sent == []  # the failed upload's queued job was dropped with it
    ids = upload(
        client, admin, project["id"], [trajectory_json(rng), trajectory_json(rng, frames=False)]
    )
    assert dispatcher.sent == [("recouple.render_trajectory", {"trajectory_id": ids[0]})]


def test_a_dispatcher_failure_keeps_the_upload(client: TestClient, app: FastAPI) -> None:
    def refuse(trajectory_id: str) -> None:
        raise ConnectionError("broker down")

    app.state.dispatcher.jobs["recouple.render_trajectory"] = refuse
    admin = admin_token(app)
    project = create_project(client, admin)
    assert (
        len(upload(client, admin, project["id"], [trajectory_json(np.random.default_rng(8))])) == 1
    )
    listed = client.get(f"/api/v1/projects/{project['id']}/trajectories", headers=auth(admin))
    assert [t["render_status"] for t in listed.json()["items"]] == ["pending"]


def test_npz_arrays_may_not_expand_beyond_the_limit(clean_db: str, tmp_path: Any) -> None:
    settings = Settings(database_url=clean_db, data_dir=tmp_path, max_decoded_bytes=100_000)
    app = build_app(settings)
    obs, actions = np.zeros((3000, 4)), np.zeros((3000, 2))  # 144 kB, valid otherwise
    buf = io.BytesIO()
    np.savez_compressed(buf, obs=obs, actions=actions)  # a few hundred bytes compressed
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin)
        url = f"/api/v1/projects/{project['id']}/trajectories"
        files = [("files", ("z.npz", buf.getvalue()))]
        resp = client.post(url, files=files, headers=auth(admin))
        assert resp.status_code == 413, resp.text
        assert resp.json()["detail"].startswith("files[0] (z.npz): the arrays expand to 144000")
        assert _count(app) == 0
