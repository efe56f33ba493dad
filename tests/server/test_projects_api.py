"""Auth, projects and annotators."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.db.models import Annotator
from tests.server.factories import admin_token, auth, create_annotator_token, create_project


def test_only_health_and_sign_in_are_open(client: TestClient) -> None:
    assert client.get("/api/v1/health").json() == {"status": "ok"}
    for method, path in [
        ("get", "/api/v1/projects"),
        ("post", "/api/v1/projects"),
        ("get", "/api/v1/auth/me"),
        ("get", "/api/v1/projects/00000000-0000-0000-0000-000000000000/stats"),
    ]:
        resp = client.request(method, path)
        assert resp.status_code == 401, path
        assert resp.json()["error"] == "unauthorized"
    bad = client.get("/api/v1/projects", headers=auth("rcp_wrong"))
    assert bad.status_code == 401 and bad.json()["detail"] == "unknown token"


def test_tokens_are_stored_hashed_and_sign_in_sets_a_cookie(
    client: TestClient, app: FastAPI
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    token = create_annotator_token(client, admin, project["id"], name="alice")
    with app.state.sessionmaker() as session:
        hashes = [a.token_hash for a in session.query(Annotator).all()]
    assert token not in hashes and admin not in hashes and all(len(h) == 64 for h in hashes)
    assert client.post("/api/v1/auth/sign-in", json={"token": "nope"}).status_code == 401
    resp = client.post("/api/v1/auth/sign-in", json={"token": token})
    assert resp.status_code == 200 and resp.json()["name"] == "alice"
    me = client.get("/api/v1/auth/me")  # the cookie alone authenticates
    assert me.status_code == 200 and me.json()["role"] == "annotator"


def test_annotators_cannot_administer_or_see_other_projects(
    client: TestClient, app: FastAPI
) -> None:
    admin = admin_token(app)
    mine, other = create_project(client, admin), create_project(client, admin)
    token = create_annotator_token(client, admin, mine["id"])
    listed = client.get("/api/v1/projects", headers=auth(token)).json()
    assert [p["id"] for p in listed["items"]] == [mine["id"]]
    assert client.get(f"/api/v1/projects/{other['id']}", headers=auth(token)).status_code == 404
    body = {
        "name": "x",
        "task_text": "t",
        "observation_shape": [2],
        "action_dim": 1,
        "segment_length": 2,
    }
    resp = client.post("/api/v1/projects", json=body, headers=auth(token))
    assert resp.status_code == 403 and resp.json()["error"] == "forbidden"
    resp = client.post(
        f"/api/v1/projects/{mine['id']}/annotators", json={"name": "y"}, headers=auth(token)
    )
    assert resp.status_code == 403


def test_project_validation_names_the_field(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    project = create_project(client, admin, name="dup")
    assert project["segment_length"] == 6
    resp = client.post(
        "/api/v1/projects",
        json={
            "name": "dup",
            "task_text": "t",
            "observation_shape": [2],
            "action_dim": 1,
            "segment_length": 2,
        },
        headers=auth(admin),
    )
    assert resp.status_code == 409 and resp.json()["detail"].startswith("name")
    cases: list[tuple[dict[str, Any], str]] = [
        ({"action_dim": 0}, "action_dim"),
        ({"observation_shape": [0]}, "observation_shape"),
        ({"observation_kind": "image", "observation_shape": [8, 8]}, "observation_shape"),
        ({"colour": "red"}, "colour"),
    ]
    for override, field in cases:
        body = {
            "name": "n",
            "task_text": "t",
            "observation_shape": [2],
            "action_dim": 1,
            "segment_length": 2,
        }
        resp = client.post("/api/v1/projects", json={**body, **override}, headers=auth(admin))
        assert resp.status_code == 422, override
        assert field in resp.json()["detail"], resp.json()
    resp = client.post(
        "/api/v1/projects",
        content=b"{not json",
        headers={**auth(admin), "content-type": "application/json"},
    )
    assert resp.status_code == 422 and resp.json()["error"] == "invalid_input"


def test_only_renderable_simulators_are_accepted(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    assert create_project(client, admin, simulator="metaworld:push-wall")["simulator"]
    body = {"name": "s", "task_text": "t", "observation_shape": [39], "action_dim": 4}
    for simulator, message in [
        ("maniskill:PickCube", "no renderer"),
        ("metaworld:fly", "unknown Meta-World task"),
        ("not a simulator", "pattern"),
    ]:
        resp = client.post(
            "/api/v1/projects",
            json={**body, "segment_length": 2, "simulator": simulator},
            headers=auth(admin),
        )
        assert resp.status_code == 422 and "simulator" in resp.json()["detail"], resp.json()
        assert message in resp.json()["detail"]


def test_sign_out_needs_a_token(client: TestClient, app: FastAPI) -> None:
    assert client.post("/api/v1/auth/sign-out").status_code == 401
    assert client.post("/api/v1/auth/sign-out", headers=auth("rcp_wrong")).status_code == 401
    admin = admin_token(app)
    assert client.post("/api/v1/auth/sign-in", json={"token": admin}).status_code == 200
    resp = client.post("/api/v1/auth/sign-out")  # the cookie is the token
    assert resp.status_code == 204 and "recouple_token=" in resp.headers["set-cookie"]


def test_guidelines_are_set_by_an_admin_and_read_by_annotators(
    client: TestClient, app: FastAPI
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    assert project["guidelines"] == ""
    token = create_annotator_token(client, admin, project["id"])
    url = f"/api/v1/projects/{project['id']}"
    text = "# Push\nPrefer the arm that **reaches** the goal."
    resp = client.patch(url, json={"guidelines": text}, headers=auth(admin))
    assert resp.status_code == 200 and resp.json()["guidelines"] == text
    assert client.get(url, headers=auth(token)).json()["guidelines"] == text
    assert client.patch(url, json={"guidelines": "x"}, headers=auth(token)).status_code == 403
    resp = client.patch(url, json={"guidelines": "x" * 20_001}, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("guidelines")
    resp = client.patch(url, json={"name": "renamed"}, headers=auth(admin))
    assert resp.status_code == 422


def test_guidelines_with_nul_are_refused_naming_the_field(client: TestClient, app: FastAPI) -> None:
    admin = admin_token(app)
    body = {
        "name": "nul",
        "task_text": "t",
        "observation_shape": [4],
        "action_dim": 2,
        "segment_length": 2,
        "guidelines": "a\x00b",
    }
    resp = client.post("/api/v1/projects", json=body, headers=auth(admin))
    assert resp.status_code == 422 and "guidelines" in resp.json()["detail"], resp.text
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}"
    resp = client.patch(url, json={"guidelines": "a\x00b"}, headers=auth(admin))
    assert resp.status_code == 422 and "guidelines" in resp.json()["detail"], resp.text
