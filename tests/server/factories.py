"""Small keyword-only helpers that build test data through the API (or the DB for admins)."""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.db.models import Role
from server.db.session import unit_of_work
from server.projects.service import create_annotator

SEGMENT = 6


def auth(token: str) -> dict[str, str]:
    """The Authorization header for ``token``."""
    return {"Authorization": f"Bearer {token}"}


def admin_token(app: FastAPI, *, name: str = "admin") -> str:
    """A new admin's token, written straight to the database (as the CLI does)."""
    with unit_of_work(app.state.sessionmaker, app.state.dispatcher) as session:
        _, token = create_annotator(session, name, Role.ADMIN, None)
    return token


def create_project(
    client: TestClient, admin: str, *, name: str | None = None, **overrides: Any
) -> dict[str, Any]:
    """A state-observation project (obs 4-d, action 2-d, segments of 6 steps)."""
    body = {
        "name": name or f"project-{uuid.uuid4().hex[:8]}",
        "task_text": "push the puck to the goal",
        "observation_shape": [4],
        "action_dim": 2,
        "segment_length": SEGMENT,
        **overrides,
    }
    resp = client.post("/api/v1/projects", json=body, headers=auth(admin))
    assert resp.status_code == 201, resp.text
    data: dict[str, Any] = resp.json()
    return data


def create_annotator_token(
    client: TestClient, admin: str, project_id: str, *, name: str = "ann"
) -> str:
    """A new annotator of the project; returns the token."""
    resp = client.post(
        f"/api/v1/projects/{project_id}/annotators", json={"name": name}, headers=auth(admin)
    )
    assert resp.status_code == 201, resp.text
    token: str = resp.json()["token"]
    return token


def trajectory_json(
    rng: np.random.Generator, *, steps: int = 12, frames: bool = True
) -> dict[str, Any]:
    """One random trajectory as JSON lists, with small 32x32 frames by default."""
    traj: dict[str, Any] = {
        "obs": rng.normal(size=(steps, 4)).round(4).tolist(),
        "actions": rng.uniform(-1, 1, size=(steps, 2)).round(4).tolist(),
        "source": "test",
    }
    if frames:
        traj["frames"] = rng.integers(0, 256, size=(steps, 32, 32, 3)).tolist()
    return traj


def upload(
    client: TestClient, admin: str, project_id: str, trajectories: list[dict[str, Any]]
) -> list[str]:
    """Upload trajectories as JSON; returns the new ids."""
    resp = client.post(
        f"/api/v1/projects/{project_id}/trajectories",
        json={"trajectories": trajectories},
        headers=auth(admin),
    )
    assert resp.status_code == 201, resp.text
    return [t["id"] for t in resp.json()["created"]]


def make_pairs(
    client: TestClient, admin: str, project_id: str, n: int, **body: Any
) -> list[dict[str, Any]]:
    """Create ``n`` uniform pairs; returns them."""
    resp = client.post(
        f"/api/v1/projects/{project_id}/queries",
        json={"n_pairs": n, "seed": 0, **body},
        headers=auth(admin),
    )
    assert resp.status_code == 201, resp.text
    items: list[dict[str, Any]] = resp.json()["items"]
    return items


def labelling_setup(
    client: TestClient, app: FastAPI, *, n_traj: int = 3, n_pairs: int = 4, **pair_body: Any
) -> tuple[str, str, str]:
    """(admin token, project id, annotator token) with rendered trajectories and pairs."""
    admin = admin_token(app)
    project = create_project(client, admin)
    rng = np.random.default_rng(0)
    upload(client, admin, project["id"], [trajectory_json(rng) for _ in range(n_traj)])
    make_pairs(client, admin, project["id"], n_pairs, **pair_body)
    return admin, project["id"], create_annotator_token(client, admin, project["id"])


def next_query(
    client: TestClient, token: str, project_id: str, exclude: list[str] | None = None
) -> dict[str, Any]:
    """POST .../queries/next; returns the body (asserting 200)."""
    resp = client.post(
        f"/api/v1/projects/{project_id}/queries/next",
        json={"exclude": exclude or []},
        headers=auth(token),
    )
    assert resp.status_code == 200, resp.text
    data: dict[str, Any] = resp.json()
    return data
