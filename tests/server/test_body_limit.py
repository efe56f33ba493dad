"""JSON write routes refuse a large body before reading it all, token or not."""

from __future__ import annotations

import asyncio
import json
import uuid
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.types import Message, Receive, Scope, Send

from server.body_limit import JsonBodyLimit
from server.config import Settings
from tests.server.factories import auth, labelling_setup, next_query


def _chunks(n_mib: int, read: list[int]) -> Iterator[bytes]:
    for _ in range(n_mib):
        read.append(1)
        yield b" " * 2**20


@pytest.mark.parametrize("declared", [True, False], ids=["content-length", "chunked"])
def test_a_body_over_the_limit_is_refused_before_the_token_is_checked(
    client: TestClient, settings: Settings, declared: bool
) -> None:
    limit_mib = settings.max_json_bytes // 2**20
    read: list[int] = []
    url = f"/api/v1/projects/{uuid.uuid4()}/queries/next"
    headers = {**auth("rcp_garbage"), "content-type": "application/json"}
    body: bytes | Iterator[bytes] = _chunks(limit_mib + 40, read)
    if declared:
        body = b" " * (settings.max_json_bytes + 1)
    resp = client.post(url, content=body, headers=headers)
    assert resp.status_code == 413 and resp.json()["error"] == "payload_too_large", resp.text
    assert resp.json()["detail"].startswith("body:")


def test_bodies_under_the_limit_and_large_uploads_still_pass(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=2)
    padded = b'{"exclude": []' + b" " * 500_000 + b"}"  # half a MiB of JSON whitespace
    resp = client.post(
        f"/api/v1/projects/{project_id}/queries/next",
        content=padded,
        headers={**auth(token), "content-type": "application/json"},
    )
    assert resp.status_code == 200, resp.text
    assert next_query(client, token, project_id)["query"] is not None
    big = b'{"trajectories": [' + b" " * (2 * app.state.settings.max_json_bytes) + b"]}"
    resp = client.post(
        f"/api/v1/projects/{project_id}/trajectories",
        content=big,
        headers={**auth(admin), "content-type": "application/json"},
    )
    assert resp.status_code != 413, resp.text  # uploads have their own, larger limit


def test_the_middleware_stops_receiving_at_the_limit() -> None:
    """At the ASGI level (the test client reads a streamed body whole before sending it)."""
    received: list[int] = []
    sent: list[Message] = []
    called: list[bool] = []

    async def receive() -> Message:
        received.append(1)
        return {"type": "http.request", "body": b" " * 1000, "more_body": True}  # endless

    async def send(message: Message) -> None:
        sent.append(message)

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        called.append(True)

    scope = {"type": "http", "method": "POST", "path": "/api/v1/queries/x/annotation"}
    asyncio.run(JsonBodyLimit(app, limit=10_000)(dict(scope, headers=[]), receive, send))
    assert not called and len(received) == 11  # 11 000 bytes: one chunk past the limit
    assert sent[0]["status"] == 413
    assert json.loads(sent[1]["body"])["error"] == "payload_too_large"
