"""Render jobs: simulator states re-rendered, cached by content hash, failures recorded."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server import demo
from server.config import Settings
from server.db.models import Project, RenderStatus, Trajectory
from server.rendering import requeue_pending, video_path
from server.video import count_frames, encode_mp4
from tests.server.conftest import InlineDispatcher, build_app
from tests.server.factories import admin_token, auth, create_project, make_pairs, next_query


def _states_traj(rng: np.random.Generator, steps: int = 10) -> dict[str, Any]:
    return {
        "obs": rng.normal(size=(steps, 4)).tolist(),
        "actions": rng.normal(size=(steps, 2)).tolist(),
        "states": rng.normal(size=(steps, 7)).tolist(),
    }


def _upload(
    client: TestClient, admin: str, project_id: str, trajs: list[dict[str, Any]]
) -> list[str]:
    resp = client.post(
        f"/api/v1/projects/{project_id}/trajectories",
        json={"trajectories": trajs},
        headers=auth(admin),
    )
    assert resp.status_code == 201, resp.text
    return [t["id"] for t in resp.json()["created"]]


def test_states_are_rendered_once_per_content(settings: Settings) -> None:
    calls: list[int] = []

    def renderer(simulator: str, states: np.ndarray, size: int) -> np.ndarray:
        assert simulator == "metaworld:push" and size == 256
        calls.append(len(states))
        return np.zeros((len(states), 16, 16, 3), dtype=np.uint8)

    app = build_app(settings, renderer)
    with TestClient(app) as client:
        admin = admin_token(app)
        rng = np.random.default_rng(0)
        traj = _states_traj(rng)
        first = create_project(client, admin, simulator="metaworld:push")
        second = create_project(client, admin, simulator="metaworld:push")
        (a,) = _upload(client, admin, first["id"], [traj])
        (b,) = _upload(client, admin, second["id"], [traj])
        with app.state.sessionmaker() as session:
            ta, tb = (session.get_one(Trajectory, uuid.UUID(i)) for i in (a, b))
        assert ta.render_status is tb.render_status is RenderStatus.READY
        assert ta.video_hash == tb.video_hash and calls == [10]  # the second reused the file
        assert count_frames(video_path(settings, ta.video_hash or "")) == 10


def test_each_project_renders_at_its_own_size(settings: Settings) -> None:
    app = build_app(settings)  # the fake renderer draws frames of the size asked for
    with TestClient(app) as client:
        admin = admin_token(app)
        traj = _states_traj(np.random.default_rng(0))
        default = create_project(client, admin, simulator="metaworld:push")
        large = create_project(client, admin, simulator="metaworld:push", render_size=320)
        assert default["render_size"] == 256
        ids = [_upload(client, admin, p["id"], [traj])[0] for p in (default, large)]
        with app.state.sessionmaker() as session:
            hashes = [session.get_one(Trajectory, uuid.UUID(i)).video_hash or "" for i in ids]
        assert hashes[0] != hashes[1]  # same states, another size: another video
        for video_hash, size in zip(hashes, (256, 320), strict=True):
            with av.open(str(video_path(settings, video_hash))) as container:
                stream = container.streams.video[0]
                assert (stream.width, stream.height) == (size, size)
        resp = client.post(
            "/api/v1/projects",
            json={
                "name": "tiny",
                "task_text": "push",
                "observation_shape": [4],
                "action_dim": 2,
                "segment_length": 6,
                "render_size": 16,
            },
            headers=auth(admin),
        )
        assert resp.status_code == 422 and resp.json()["detail"].startswith("render_size")


def test_a_failed_render_is_recorded_and_its_pairs_are_not_served(settings: Settings) -> None:
    def broken(simulator: str, states: np.ndarray, size: int) -> np.ndarray:
        raise RuntimeError("no GL context")

    app = build_app(settings, broken)
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin, simulator="metaworld:push")
        rng = np.random.default_rng(1)
        _upload(client, admin, project["id"], [_states_traj(rng), _states_traj(rng)])
        items = client.get(
            f"/api/v1/projects/{project['id']}/trajectories", headers=auth(admin)
        ).json()
        assert {t["render_status"] for t in items["items"]} == {"failed"}
        assert "no GL context" in items["items"][0]["render_error"]
        make_pairs(client, admin, project["id"], 2)
        body = next_query(client, admin, project["id"])
        assert body["query"] is None and "waiting for their videos" in body["reason"]


def test_pending_renders_are_requeued(settings: Settings) -> None:
    app = build_app(settings)
    dispatcher = app.state.dispatcher
    assert isinstance(dispatcher, InlineDispatcher)
    dispatcher.jobs = {"recouple.render_trajectory": lambda trajectory_id: None}  # lose the job
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin, simulator="metaworld:push")
        (traj_id,) = _upload(client, admin, project["id"], [_states_traj(np.random.default_rng(2))])
    dispatcher.sent.clear()
    assert requeue_pending(app.state.sessionmaker, dispatcher) == 1
    assert dispatcher.sent == [("recouple.render_trajectory", {"trajectory_id": traj_id})]


def _render_status_stats(session: Any) -> str | None:
    """What PostgreSQL's planner believes of ``trajectories.render_status`` (None: no stats)."""
    stmt = sa.text(
        "SELECT most_common_vals::text FROM pg_stats WHERE schemaname = current_schema()"
        " AND tablename = 'trajectories' AND attname = 'render_status'"
    )
    found = session.execute(stmt).scalar()
    return None if found is None else str(found)


@pytest.mark.postgres
def test_the_last_render_of_a_batch_refreshes_the_planner_s_statistics(
    pg_settings: Settings,
) -> None:
    app = build_app(pg_settings)
    dispatcher = app.state.dispatcher
    assert isinstance(dispatcher, InlineDispatcher)
    render = dispatcher.jobs["recouple.render_trajectory"]
    dispatcher.jobs = {"recouple.render_trajectory": lambda trajectory_id: None}  # held back
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin, simulator="metaworld:push")
        rng = np.random.default_rng(4)
        ids = _upload(client, admin, project["id"], [_states_traj(rng) for _ in range(3)])
        factory = app.state.sessionmaker
        with factory() as session, session.begin():
            # What a pair creation's ANALYZE records while the videos are still rendering.
            session.execute(sa.text("ANALYZE trajectories"))
            assert _render_status_stats(session) == "{pending}"
        render(trajectory_id=ids[0])
        with factory() as session:
            assert _render_status_stats(session) == "{pending}"  # two still pending
        render(trajectory_id=ids[1])
        render(trajectory_id=ids[2])
        with factory() as session:
            assert _render_status_stats(session) == "{ready}"


def test_encode_pads_odd_sizes_and_rejects_bad_frames(tmp_path: Path) -> None:
    frames = np.random.default_rng(3).integers(0, 255, (5, 15, 17, 3), dtype=np.uint8)
    path = encode_mp4(frames, tmp_path / "v.mp4", fps=10)
    assert count_frames(path) == 5
    with pytest.raises(ValueError, match="uint8"):
        encode_mp4(frames.astype(np.float32), tmp_path / "w.mp4", fps=10)


def test_the_demo_re_renders_videos_made_at_another_size(settings: Settings) -> None:
    app = build_app(settings)
    with TestClient(app) as client:
        admin = admin_token(app)
        project = create_project(client, admin, name=demo.DEMO_NAME, simulator="metaworld:push")
        (traj_id,) = _upload(client, admin, project["id"], [_states_traj(np.random.default_rng(0))])
        make_pairs(client, admin, project["id"], 2)
        with app.state.sessionmaker.begin() as session:
            session.get_one(Project, uuid.UUID(project["id"])).render_size = 320
        demo.seed_demo(app.state.sessionmaker, app.state.dispatcher, settings)
        with app.state.sessionmaker() as session:
            traj = session.get_one(Trajectory, uuid.UUID(traj_id))
        assert traj.render_status is RenderStatus.READY
        with av.open(str(video_path(settings, traj.video_hash or ""))) as container:
            assert container.streams.video[0].width == 320


def _frames_traj(size: int, steps: int = 6) -> dict[str, Any]:
    """A trajectory with uploaded frames: a grey floor with a 4-pixel red square."""
    frames = np.full((steps, size, size, 3), 200, dtype=np.uint8)
    frames[:, 8:12, 8:12] = (220, 30, 30)
    rng = np.random.default_rng(size)  # another size, another trajectory
    return {
        "obs": rng.normal(size=(steps, 4)).tolist(),
        "actions": rng.normal(size=(steps, 2)).tolist(),
        "frames": frames.tolist(),
    }


def _first_frame(settings: Settings, video_hash: str) -> np.ndarray:
    with av.open(str(video_path(settings, video_hash))) as container:
        frame = next(container.decode(video=0))
        return np.asarray(frame.to_ndarray(format="rgb24"))


def test_uploaded_frames_are_enlarged_to_the_render_size_by_a_whole_factor(
    settings: Settings,
) -> None:
    app = build_app(settings)
    with TestClient(app) as client:
        admin = admin_token(app)
        small = create_project(client, admin)  # render_size 256
        larger = create_project(client, admin, render_size=512)
        (a,) = _upload(client, admin, small["id"], [_frames_traj(64)])
        (b,) = _upload(client, admin, larger["id"], [_frames_traj(64)])
        (c,) = _upload(client, admin, small["id"], [_frames_traj(300)])
        with app.state.sessionmaker() as session:
            hashes = [session.get_one(Trajectory, uuid.UUID(i)).video_hash or "" for i in (a, b, c)]
    assert hashes[0] != hashes[1]  # the same frames at another render size: another video
    shapes = [_first_frame(settings, h).shape for h in hashes]
    assert shapes == [(256, 256, 3), (512, 512, 3), (300, 300, 3)]  # never shrunk
    image = _first_frame(settings, hashes[0]).astype(int)
    # The 4x4 square became 16x16 pixels at 32..48, red inside, grey outside its edge.
    assert np.abs(image[33:47, 33:47] - (220, 30, 30)).max() < 40
    assert np.abs(image[33:47, 49:60] - 200).max() < 30
    assert np.abs(image[20:31, 33:47] - 200).max() < 30


def test_upscaling_pads_an_odd_result_and_refuses_a_bad_scale(tmp_path: Path) -> None:
    frames = np.zeros((3, 5, 7, 3), dtype=np.uint8)
    path = encode_mp4(frames, tmp_path / "v.mp4", fps=10, scale=3)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert (stream.width, stream.height) == (22, 16)  # 21x15, padded to even
    with pytest.raises(ValueError, match="scale"):
        encode_mp4(frames, tmp_path / "w.mp4", fps=10, scale=0)
