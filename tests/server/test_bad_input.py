"""Arbitrary JSON thrown at the write endpoints: always a 4xx ``{error, detail}``, never a 5xx."""

from __future__ import annotations

import json
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.server.factories import auth, labelling_setup, next_query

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
@given(
    body=JSON,
    which=st.sampled_from(
        ["upload", "annotation", "revision", "pairs", "next", "project", "guidelines"]
    ),
)
def test_random_bodies_get_a_4xx(client: TestClient, app: FastAPI, body: Any, which: str) -> None:
    if not hasattr(app.state, "fixture"):
        app.state.fixture = labelling_setup(client, app, n_pairs=2)
    admin, project_id, token = app.state.fixture
    query = next_query(client, token, project_id)["query"]
    query_id = query["query_id"] if query else "00000000-0000-0000-0000-000000000000"
    method, url, who = {
        "upload": ("POST", f"/api/v1/projects/{project_id}/trajectories", admin),
        "annotation": ("POST", f"/api/v1/queries/{query_id}/annotation", token),
        "revision": ("PUT", f"/api/v1/queries/{query_id}/annotation", token),
        "pairs": ("POST", f"/api/v1/projects/{project_id}/queries", admin),
        "next": ("POST", f"/api/v1/projects/{project_id}/queries/next", token),
        "project": ("POST", "/api/v1/projects", admin),
        "guidelines": ("PATCH", f"/api/v1/projects/{project_id}", admin),
    }[which]
    headers = {**auth(who), "content-type": "application/json"}
    resp = client.request(method, url, content=json.dumps(body), headers=headers)
    if resp.status_code < 300:
        return  # a random body can be valid (e.g. {} for next)
    assert 400 <= resp.status_code < 500, resp.text
    payload = resp.json()
    assert set(payload) == {"error", "detail"} and payload["detail"]
