"""The demo project with real Meta-World rollouts and rendering (marked ``sim``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa

from server import demo
from server.config import Settings
from server.db.models import Project, Query, RenderStatus, Trajectory
from server.db.session import make_engine, make_sessionmaker
from server.jobs import RENDER_TRAJECTORY, ThreadDispatcher
from server.migrate import upgrade_database
from server.rendering import make_render_job, video_path
from server.video import count_frames

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_seed_demo_renders_metaworld_states(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(demo, "EPISODES", (("expert", 0.0, 0), ("expert", 1.0, 1)))
    monkeypatch.setattr(demo, "N_PAIRS", 3)
    settings = Settings(data_dir=tmp_path)
    upgrade_database(settings.resolved_database_url)
    factory = make_sessionmaker(make_engine(settings.resolved_database_url))
    dispatcher = ThreadDispatcher({RENDER_TRAJECTORY: make_render_job(factory, settings)})
    info = demo.seed_demo(factory, dispatcher, settings)
    dispatcher.wait(timeout=240)
    again = demo.seed_demo(factory, dispatcher, settings)
    assert again == info  # idempotent: same project, tokens reused from the data folder
    with factory() as session:
        project = session.scalars(sa.select(Project)).one()
        trajs = session.scalars(sa.select(Trajectory)).all()
        n_queries = session.scalar(sa.select(sa.func.count()).select_from(Query))
    assert project.simulator == "metaworld:push" and n_queries == 3
    assert [t.render_status for t in trajs] == [RenderStatus.READY] * 2
    for traj in trajs:
        assert count_frames(video_path(settings, traj.video_hash or "")) == traj.length
    dispatcher.shutdown()
