"""Arbitrary JSON thrown at the write endpoints: always a 4xx ``{error, detail}``, never a 5xx."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.server.factories import admin_token, auth, create_project, labelling_setup, next_query

JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(
            st.sampled_from(["obs", "actions", "frames", "states", "choice", "trajectories", "x"]),
            children,
            max_size=4,
        )
    ),
    max_leaves=30,
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(body=JSON, which=st.sampled_from(["upload", "annotation", "pairs", "next", "project"]))
def test_random_bodies_get_a_4xx(client: TestClient, app: FastAPI, body: Any, which: str) -> None:
    if not hasattr(app.state, "fixture"):
        app.state.fixture = labelling_setup(client, app, n_pairs=2)
    admin, project_id, token = app.state.fixture
    query = next_query(client, token, project_id)["query"]
    query_id = query["query_id"] if query else "00000000-0000-0000-0000-000000000000"
    url, who = {
        "upload": (f"/api/v1/projects/{project_id}/trajectories", admin),
        "annotation": (f"/api/v1/queries/{query_id}/annotation", token),
        "pairs": (f"/api/v1/projects/{project_id}/queries", admin),
        "next": (f"/api/v1/projects/{project_id}/queries/next", token),
        "project": ("/api/v1/projects", admin),
    }[which]
    resp = client.post(
        url, content=json.dumps(body), headers={**auth(who), "content-type": "application/json"}
    )
    if resp.status_code < 300:
        return  # a random body can be valid (e.g. {} for next)
    assert 400 <= resp.status_code < 500, resp.text
    payload = resp.json()
    assert set(payload) == {"error", "detail"} and payload["detail"]


def test_a_body_that_is_not_utf8_is_a_documented_400(client: TestClient, app: FastAPI) -> None:
    headers = {**auth(admin_token(app)), "content-type": "application/json"}
    resp = client.post("/api/v1/projects", content=b'{"name": "\xff\xfe"}', headers=headers)
    assert resp.status_code == 400, resp.text
    assert resp.json()["error"] == "bad_request" and resp.json()["detail"].startswith("body:")


def test_a_wrong_method_is_405_with_the_allow_header(client: TestClient) -> None:
    resp = client.delete("/api/v1/projects")
    assert resp.status_code == 405 and resp.json()["error"] == "method_not_allowed"
    assert set(resp.headers["allow"].replace(" ", "").split(",")) == {"GET", "POST"}


def test_booleans_are_not_numbers(client: TestClient, app: FastAPI) -> None:
    admin, project_id, _ = labelling_setup(client, app, n_pairs=1)
    url = f"/api/v1/projects/{project_id}/queries"
    for body, field in [({"n_pairs": 1, "seed": False}, "seed"), ({"n_pairs": True}, "n_pairs")]:
        resp = client.post(url, json=body, headers=auth(admin))
        assert resp.status_code == 422 and resp.json()["detail"].startswith(field), resp.text
    ok = client.post(url, json={"n_pairs": 1, "seed": 0}, headers=auth(admin))
    assert ok.status_code == 201, ok.text


@pytest.mark.parametrize("number", [2**31, 2**63, 2**64 + 1])
@pytest.mark.parametrize("action", ["promote", "evaluate"])
def test_out_of_range_version_numbers_are_a_422(
    client: TestClient, app: FastAPI, number: int, action: str
) -> None:
    admin = admin_token(app)
    project = create_project(client, admin)
    url = f"/api/v1/projects/{project['id']}/models/{number}/{action}"
    resp = client.post(url, headers=auth(admin))
    assert resp.status_code == 422 and resp.json()["detail"].startswith("version:"), resp.text
