"""The scoring hot path: a known key's plain ``/score`` request answered below FastAPI.

A rollout loop POSTs one trajectory per episode, so the cost of one small request is the
product's speed. Profiled under load (py-spy, bench/scoring.py), routing through FastAPI's
middleware and dependency layers and two thread-pool hops cost more than decoding the body
and the forward pass. This pure ASGI middleware answers the common case itself, with the
route's own code (:func:`server.scoring.service.answer`), so the bytes out are the same:

- ``POST /api/v1/projects/{id}/score`` with no query string (no ``rationale`` or
  ``ensemble_std`` parameter);
- an ``Authorization: Bearer`` key whose grant is cached (:mod:`server.scoring.grants`: the
  key's first request in ``scoring_cache_seconds`` goes the full way and fills it, which is
  also how a revocation or a promotion reaches this path, within that bound);
- a declared ``Content-Length`` within ``max_upload_bytes``.

Anything else, and any request this path cannot answer (a malformed body, shapes that do not
match, an unreadable checkpoint), goes on to the full route with its body replayed: every
refusal, its status and its wording, and the OpenAPI schema belong to the route alone.

Bodies up to ``SMALL_BYTES`` (a 64-step Meta-World trajectory is 40 KB of JSON, 11 KB of
float32) are decoded and scored on one thread of their own, the scorer thread: the forward
pass releases the GIL, so the event loop reads and parses the next requests on the other core
meanwhile. The thread takes every body waiting when it starts a round, and scores their
trajectories together (one forward pass per model, length and task): under load, the requests
that arrived during one round share the next one's pass. Measured at 8 clients on 2 shared
cores (float32 bodies, one run each, so noisy), before rounds were batched, one such thread
served 392 req/s at 2.2 ms of server CPU a request; scoring on the event loop itself 188 req/s
(3.4 ms), two threads 275 and four 294 (their GIL handoffs cost more than the overlap gains).
Larger bodies (batches) go to the thread pool, so that they never
hold up a rollout loop's small requests. Turn the path off with
``RECOUPLE_SCORING_FAST_PATH=false``; bench/scoring.py measures the route alone beside it.
"""

from __future__ import annotations

import asyncio
import re
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers, State
from starlette.types import ASGIApp, Receive, Scope, Send

from server.body_limit import read_body, replay, send_json
from server.fields import path_uuid
from server.scoring import service
from server.scoring.grants import Grant
from server.security import bearer_of, hash_token

SMALL_BYTES = 256 * 1024
_SCORE_PATH = re.compile(r"^/api/v1/projects/([0-9a-fA-F-]{32,36})/score$")


class ScoreFastPath:
    """Pure ASGI middleware in front of the app (see the module's docstring).

    Args:
        app: The application behind it.
        state: The FastAPI app's state: its settings, scoring grants and (once the first
            ``/score`` request made it) scorer cache.

    Attributes:
        served: Requests answered here rather than by the route.
        passes: The scorer thread's rounds; the requests of one round share forward passes.
        scorer: The scorer thread (a test can occupy it to gather a round).
    """

    def __init__(self, app: ASGIApp, state: State) -> None:
        self.app, self.state = app, state
        self.served = 0
        self.passes = 0
        self.scorer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="score")
        self._waiting: list[_Small] = []
        self._lock = threading.Lock()
        self._draining = False
        state.scoring_fast_path = self  # where tests and benchmarks read ``served``

    @property
    def waiting(self) -> int:
        """Small bodies queued for the scorer thread's next round."""
        with self._lock:
            return len(self._waiting)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        project_id = _plain_score(scope)
        if project_id is None:
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        grant = self._grant(project_id, headers)
        if grant is None:
            await self.app(scope, receive, send)
            return
        messages, body = await read_body(receive)
        content = None if body is None else await self._answer(headers, grant, body)
        if content is None:
            await self.app(scope, replay(messages, receive), send)
            return
        self.served += 1
        await send_json(send, 200, content)

    def _grant(self, project_id: uuid.UUID, headers: Headers) -> Grant | None:
        """The caller's cached grant, when the request is one this path may answer."""
        if getattr(self.state, "scorer_cache", None) is None:
            return None
        length = headers.get("content-length", "")
        if not length.isdigit() or int(length) > self.state.settings.max_upload_bytes:
            return None
        token = bearer_of(headers.get("authorization", ""))
        if token is None:
            return None
        grant: Grant | None = self.state.scoring_grants.get(hash_token(token), project_id)
        return grant

    async def _answer(self, headers: Headers, grant: Grant, body: bytes) -> bytes | None:
        """The route's answer to ``body``, or None where the route must answer instead."""
        if len(body) <= SMALL_BYTES:
            return await self._answer_small(headers, grant, body)
        settings, cache = self.state.settings, self.state.scorer_cache

        def work() -> bytes:
            return service.answer(body, headers, grant, settings, cache)

        try:
            return await run_in_threadpool(work)
        except Exception:  # the route answers, and refuses, in its own words
            return None

    async def _answer_small(self, headers: Headers, grant: Grant, body: bytes) -> bytes | None:
        """Queue the body for the scorer thread, which takes all that wait in one round."""
        loop = asyncio.get_running_loop()
        small = _Small(body, headers, grant, loop, loop.create_future())
        with self._lock:
            self._waiting.append(small)
            start, self._draining = not self._draining, True
        if start:
            self.scorer.submit(self._drain)
        return await small.answer

    def _drain(self) -> None:
        """On the scorer thread: answer what waits, in rounds, until nothing does.

        A round's trajectories share forward passes (:func:`service.answer_many`): under load
        the requests that arrived during one round are scored together in the next.
        """
        settings, cache = self.state.settings, self.state.scorer_cache
        while True:
            with self._lock:
                batch, self._waiting = self._waiting, []
                if not batch:
                    self._draining = False
                    return
            requests = [(b.body, b.headers, b.grant) for b in batch]
            try:
                answers = service.answer_many(requests, settings, cache)
            except Exception:  # the route answers, and refuses, in its own words
                answers = [None] * len(batch)
            self.passes += 1
            for small, content in zip(batch, answers, strict=True):
                small.loop.call_soon_threadsafe(_settle, small.answer, content)


@dataclass(frozen=True)
class _Small:
    """A small body waiting for the scorer thread, and where its answer goes."""

    body: bytes
    headers: Headers
    grant: Grant
    loop: asyncio.AbstractEventLoop
    answer: asyncio.Future[bytes | None]


def _settle(answer: asyncio.Future[bytes | None], content: bytes | None) -> None:
    if not answer.done():  # a request whose client went away was cancelled
        answer.set_result(content)


def _plain_score(scope: Scope) -> uuid.UUID | None:
    """The project of ``POST /api/v1/projects/{id}/score`` over HTTP with no query string."""
    if scope["type"] != "http" or scope["method"] != "POST" or scope["query_string"]:
        return None
    match = _SCORE_PATH.match(scope["path"])
    return None if match is None else path_uuid(match[1])
