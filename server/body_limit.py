"""A cap on JSON bodies, applied before any route reads them.

FastAPI reads and decodes a route's JSON body before it resolves the route's dependencies, so
the token check comes after the whole body is in memory. The two routes that take large bodies
(trajectory uploads and ``/score``) check the token first and stream the body under their own
limit (``max_upload_bytes``); every other write route takes small JSON, and this middleware
refuses a body over ``max_json_bytes`` with 413 as soon as its declared length, or the bytes
received so far, exceed it. A caller without a valid token can then make the server hold at
most ``max_json_bytes`` per request.
"""

from __future__ import annotations

import re

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.errors import error_response

#: Routes that stream their body under ``max_upload_bytes`` after checking the token.
LARGE_BODY_ROUTES = re.compile(r"^/api/v1/projects/[^/]+/(trajectories|score)/?$")
_WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class JsonBodyLimit:
    """Pure ASGI middleware: 413 for a body over ``limit`` bytes outside LARGE_BODY_ROUTES."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] not in _WRITES
            or LARGE_BODY_ROUTES.match(scope["path"])
        ):
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.limit:
            await self._refuse(scope, receive, send, f"{declared} bytes")
            return
        messages: list[Message] = []
        size = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            size += len(message.get("body", b""))
            if size > self.limit:
                await self._refuse(scope, receive, send, f"more than {self.limit} bytes")
                return
            if not message.get("more_body", False):
                break
        await self.app(scope, replay(messages, receive), send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, size: str) -> None:
        detail = f"body: {size} exceeds the JSON body limit of {self.limit} bytes"
        response = error_response(413, "payload_too_large", detail, {"Connection": "close"})
        await response(scope, receive, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope["headers"]:
        if name == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isdigit() else None
    return None


def replay(messages: list[Message], receive: Receive) -> Receive:
    """A ``receive`` that gives the buffered messages, then defers to the real one."""
    pending = list(messages)

    async def replay() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replay


async def read_body(receive: Receive) -> tuple[list[Message], bytes | None]:
    """The messages received and the whole body, or None for the body on a disconnect.

    The caller checked the declared ``Content-Length`` against its limit; the server (h11,
    httptools) refuses a body longer than it declared.
    """
    messages: list[Message] = []
    chunks: list[bytes] = []
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            return messages, None
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return messages, b"".join(chunks)


async def send_json(send: Send, status: int, content: bytes) -> None:
    """A whole JSON response, as a route's ``Response(content, media_type=...)`` sends it."""
    headers = [(b"content-type", b"application/json")]
    headers.append((b"content-length", str(len(content)).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": content})
