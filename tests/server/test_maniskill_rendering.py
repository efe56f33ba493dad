"""A ManiSkill project's uploaded simulator states are re-rendered by the real renderer."""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from recouple_core.simulators.maniskill import ScriptedOracle, make_env, rollout
from server.config import Settings
from server.db.models import RenderStatus, Trajectory
from server.rendering import simulator_frames, video_path
from server.video import count_frames
from tests.server.conftest import build_app
from tests.server.factories import SEGMENT, admin_token, auth, create_project
from tests.server.test_rendering import _upload

SIMULATOR = "maniskill:MS-Pick-Larger-v1"


@pytest.mark.sim
@pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning")
def test_maniskill_states_are_rendered_once_per_content(settings: Settings) -> None:
    env = make_env("pick", "larger")
    try:
        ep = rollout(env, ScriptedOracle("pick"), seed=1, steps=SEGMENT, record_states=True)
    finally:
        env.close()
    assert ep.states is not None
    traj = {
        "obs": ep.obs[:-1].tolist(),
        "actions": ep.actions.tolist(),
        "states": ep.states[:-1].tolist(),
    }
    calls: list[int] = []

    def renderer(simulator: str, states: np.ndarray, size: int) -> np.ndarray:
        calls.append(len(states))
        return simulator_frames(simulator, states, size)

    app = build_app(settings, renderer)
    with TestClient(app) as client:
        admin = admin_token(app)
        spec: dict[str, Any] = {"simulator": SIMULATOR, "observation_shape": [52], "action_dim": 7}
        first, second = (create_project(client, admin, **spec) for _ in range(2))
        (a,) = _upload(client, admin, first["id"], [traj])
        (b,) = _upload(client, admin, second["id"], [traj])
        with app.state.sessionmaker() as session:
            ta, tb = (session.get_one(Trajectory, uuid.UUID(i)) for i in (a, b))
        assert ta.render_status is tb.render_status is RenderStatus.READY, ta.render_error
        assert ta.video_hash == tb.video_hash and calls == [SEGMENT]  # the second reused it
        assert count_frames(video_path(settings, ta.video_hash or "")) == SEGMENT


def test_only_registered_maniskill_envs_are_accepted(settings: Settings) -> None:
    app = build_app(settings)
    with TestClient(app) as client:
        admin = admin_token(app)
        body = {"name": "m", "task_text": "t", "observation_shape": [52], "action_dim": 7}
        resp = client.post(
            "/api/v1/projects",
            json={**body, "segment_length": 2, "simulator": "maniskill:MS-Fly-Larger-v1"},
            headers=auth(admin),
        )
        assert resp.status_code == 422, resp.text
        assert "no renderer for ManiSkill env 'MS-Fly-Larger-v1'" in resp.json()["detail"]
