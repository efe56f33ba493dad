"""The labelling hot path: a known token's next-query and submit answered below FastAPI.

Every label is two requests, ``POST /api/v1/projects/{id}/queries/next`` and ``POST
/api/v1/queries/{id}/annotation``, so their fixed cost is what an annotation team's
throughput is made of. As for ``/score`` (:mod:`server.scoring.fast_path`), FastAPI's
middleware, routing and dependency layers cost a large share of a small request's CPU. This
pure ASGI middleware answers the common case itself with the routes' own units of work
(:func:`server.annotation.router.lease_work`, :func:`~server.annotation.router.answer_work`),
so the bytes out are the routes':

- one of the two paths, over HTTP, ``POST``;
- a token (``Authorization: Bearer``, or the page's session cookie, as the routes take it)
  found in the app's :class:`server.deps.KnownTokens`, or looked up as the routes look it up
  and put there (an unknown token goes to the route, which refuses it; the unit of work
  loads the annotator again, so a removed one is refused however fresh the entry);
- ``Content-Type: application/json`` and a declared ``Content-Length`` within
  ``max_json_bytes``;
- a body that parses and validates as the route's body model (parsed as FastAPI parses it:
  ``json.loads``, then the model's validation in Python mode).

Anything else, and any request whose unit of work fails (an unknown query, a conflict, a
busy database), goes on to the route with its body replayed; a failed unit of work rolled
back, so the route then does the same work again and answers, or refuses, in its own words.
Every refusal, its status and its wording, and the OpenAPI schema belong to the routes alone.
Turn the path off with ``RECOUPLE_LABEL_FAST_PATH=false``.

On SQLite the unit of work runs on the event loop's thread, with the writers' gate taken
without waiting (:meth:`LabelFastPath._inline`; ``RECOUPLE_LABEL_INLINE_WRITES=false`` keeps
worker threads); on PostgreSQL on one of a few worker threads (:class:`_PerLoop`):
``RECOUPLE_LABEL_DB_THREADS``, or by default as many as the database's round trip asks for
(:func:`threads_for`), measured once as the app starts (the middleware is built then, on the
loop's thread: 22 round trips); a waiting next-query before a waiting answer
(:class:`server.annotation.scheduling.LeasesFirst`; ``RECOUPLE_LABEL_LEASES_FIRST=false`` serves
them in arrival order).
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading
import time
import uuid
import weakref
from collections.abc import Callable
from contextlib import nullcontext
from typing import Any, TypeVar

import anyio
import anyio.to_thread
import sqlalchemy as sa
from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers, State
from starlette.types import ASGIApp, Receive, Scope, Send

from server.annotation.router import LEASE_IS_DURABLE, answer_work, lease_work
from server.annotation.scheduling import ANSWER, LEASE, LeasesFirst
from server.annotation.schemas import AnnotationCreate, NextQueryRequest
from server.body_limit import read_body, replay, send_json
from server.config import Settings
from server.db.models import Annotator
from server.db.session import SQLITE_GATE_TIMEOUT, InlineWrite, WalSync, WriteGate, write_gate
from server.deps import holder_of, run_as_caller, token_of
from server.fields import path_uuid
from server.security import hash_token

log = logging.getLogger(__name__)

_UUID = "([0-9a-fA-F-]{32,36})"
_NEXT = re.compile(rf"^/api/v1/projects/{_UUID}/queries/next$")
_ANSWER = re.compile(rf"^/api/v1/queries/{_UUID}/annotation$")
M = TypeVar("M", bound=BaseModel)


class LabelFastPath:
    """Pure ASGI middleware in front of the app (see the module's docstring).

    Args:
        app: The application behind it.
        state: The FastAPI app's state: its settings, sessions, known tokens and generator.

    Attributes:
        served: Requests answered here rather than by the routes.
        threads: The worker threads of each loop's units of work (PostgreSQL).
        round_trip_s: The database's round trip that set ``threads``, where it was measured.
    """

    def __init__(self, app: ASGIApp, state: State) -> None:
        self.app, self.state = app, state
        self.served = 0
        self.inline = 0  # of which on the loop's thread
        self._loops: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, _PerLoop] = (
            weakref.WeakKeyDictionary()
        )
        self.gate = write_gate(state.engine) if state.settings.label_inline_writes else None
        self.threads, self.round_trip_s = _thread_count(state)
        state.label_fast_path = self  # where tests and benchmarks read ``served``

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        route = _label_route(scope)
        digest = None if route is None else self._digest(Headers(scope=scope))
        caller_id = None if digest is None else await self._caller(digest)
        if route is None or caller_id is None:
            await self.app(scope, receive, send)
            return
        messages, body = await read_body(receive)
        answer = None if body is None else await self._answer(route, caller_id, body)
        if answer is None:
            await self.app(scope, replay(messages, receive), send)
            return
        self.served += 1
        await send_json(send, *answer)

    def _digest(self, headers: Headers) -> str | None:
        """The token's digest, when the request is one this path may answer."""
        kind = headers.get("content-type", "")
        if kind != "application/json" and not kind.startswith("application/json;"):
            return None
        length = headers.get("content-length", "")
        if not length.isdigit() or int(length) > self.state.settings.max_json_bytes:
            return None
        token = token_of(headers)
        return hash_token(token) if token else None

    async def _caller(self, digest: str) -> uuid.UUID | None:
        """The token holder's id: from :class:`server.deps.KnownTokens`, else looked up as
        :func:`server.deps.get_caller_id` does (read-only, on this loop's thread on SQLite)
        and remembered there. None (an unknown token): the route refuses it."""
        known = self.state.known_tokens
        caller: uuid.UUID | None = known.get(digest)
        if caller is None:
            caller = await self._lookup(digest)
            if caller is not None:
                known.put(digest, caller)
        return caller

    async def _lookup(self, digest: str) -> uuid.UUID | None:
        if self.gate is not None:  # a WAL reader: no gate, no wait
            return holder_of(self.state, digest)
        return await anyio.to_thread.run_sync(
            holder_of, self.state, digest, limiter=self._here().threads
        )

    async def _answer(
        self, route: tuple[str, uuid.UUID], caller_id: uuid.UUID, body: bytes
    ) -> tuple[int, bytes] | None:
        """The route's status and body for this request, or None where the route answers."""
        kind, target = route
        state = self.state
        if kind == "next":
            lease = _parse(NextQueryRequest, body)
            if lease is None:
                return None
            work: Callable[[Session, Annotator], Any] = lease_work(
                target, lease, state.settings, state.rng
            )
            durable = LEASE_IS_DURABLE
        else:
            answer = _parse(AnnotationCreate, body)
            if answer is None:
                return None
            work, durable = answer_work(target, answer), True
        try:
            result = await self._run(LEASE if kind == "next" else ANSWER, caller_id, work, durable)
        except Exception:  # rolled back: the route does it again, and answers in its own words
            return None
        if kind == "next":
            return 200, result.model_dump_json().encode()
        read, created = result
        return (201 if created else 200), read.model_dump_json().encode()

    async def _run(
        self,
        kind: str,
        caller_id: uuid.UUID,
        work: Callable[[Session, Annotator], Any],
        durable: bool,
    ) -> Any:
        """The unit of work (a ``kind``, :data:`~server.annotation.scheduling.LEASE` or
        :data:`~server.annotation.scheduling.ANSWER`): on PostgreSQL on one of a few worker
        threads, leases first (:class:`_PerLoop`); on SQLite on this loop's thread
        (:meth:`_inline`)."""
        if self.gate is not None:
            return await self._inline(self.gate, caller_id, work, durable)
        here = self._here()
        async with nullcontext() if here.order is None else here.order.slot(kind):
            return await anyio.to_thread.run_sync(
                run_as_caller, self.state, caller_id, work, durable, limiter=here.threads
            )

    async def _inline(
        self,
        gate: WriteGate,
        caller_id: uuid.UUID,
        work: Callable[[Session, Annotator], Any],
        durable: bool,
    ) -> Any:
        """The unit of work on this loop's thread, with SQLite's gate held.

        SQLite runs one write transaction at a time, so with several on worker threads, the
        one holding the gate shared the interpreter with the others and with this loop, and
        every statement that let go of it (the driver does, for each step) could make it wait:
        at 20 annotators that doubled the time the gate was held (2.0 against 1.1 ms a
        transaction). Here the transaction runs from its ``BEGIN`` to its ``COMMIT`` without
        a switch. The labelling requests queue in an asyncio lock; only the first waits for a
        gate that another thread or process holds, on a worker thread, and the fsync of a
        durable commit is waited for on another thread too (:class:`LoopSyncs`).
        """
        here = self._here()
        async with here.writers:
            if not gate.try_acquire():
                await _take(gate)
            self.inline += 1
            inline = InlineWrite(gate)
            with inline.running():
                result = run_as_caller(self.state, caller_id, work, durable)
        if inline.ticket:
            await here.syncs_for(gate.log).wait(inline.ticket)
        return result

    def _here(self) -> _PerLoop:
        """What this path keeps for the running loop (tests run several)."""
        loop = asyncio.get_running_loop()
        here = self._loops.get(loop)
        if here is None:
            here = self._loops[loop] = _PerLoop(self.state.settings, self.threads)
        return here


BASE_THREADS = 3
"""Worker threads for a database on the same host (measured at 20 annotators: 1 thread 93
labels/s, 2 125, 3 151, 4 135, 6 126, 8 105, the thread pool's 40 98)."""
THREADS_PER_MS = 4.5
"""Threads added per millisecond of round trip (results/annotation/README.md, the sweep through
a delaying proxy)."""
MAX_THREADS = 32
ROUND_TRIPS_MEASURED = 21


def threads_for(round_trip_s: float) -> int:
    """The worker threads for a database ``round_trip_s`` away: :data:`BASE_THREADS`, and
    :data:`THREADS_PER_MS` more per millisecond of round trip, at most :data:`MAX_THREADS`.

    A thread waits out each of its unit of work's round trips (4 for an answer, 6 for a lease),
    and with the database on the same host 3 of them kept the interpreter busy; further away,
    the wait grows with the round trip and so must the threads that cover it.

    >>> threads_for(0.0001), threads_for(0.002), threads_for(1.0)
    (3, 12, 32)
    """
    return min(MAX_THREADS, BASE_THREADS + int(round_trip_s * 1000.0 * THREADS_PER_MS))


def measure_round_trip(engine: sa.Engine, n: int = ROUND_TRIPS_MEASURED) -> float:
    """The fastest of ``n`` ``SELECT 1`` on one connection of ``engine``, in seconds (after one
    untimed, which connects and begins): the fastest, since a busy machine only adds to it."""
    times = []
    with engine.connect() as conn:
        conn.exec_driver_sql("SELECT 1").scalar()
        for _ in range(n):
            start = time.perf_counter()
            conn.exec_driver_sql("SELECT 1").scalar()
            times.append(time.perf_counter() - start)
    return min(times)


def _thread_count(state: State) -> tuple[int, float | None]:
    """(worker threads, the round trip that set them or None): the setting, else from the
    measured round trip on PostgreSQL (:data:`BASE_THREADS` where it cannot be measured)."""
    chosen: int | None = state.settings.label_db_threads
    if chosen is not None:
        return chosen, None
    engine: sa.Engine = state.engine
    if engine.dialect.name != "postgresql":
        return BASE_THREADS, None
    try:
        round_trip = measure_round_trip(engine)
    except sa.exc.SQLAlchemyError as exc:
        log.warning("label fast path: no round trip measured (%s); %d threads", exc, BASE_THREADS)
        return BASE_THREADS, None
    threads = threads_for(round_trip)
    log.info(
        "label fast path: PostgreSQL round trip %.3f ms, %d worker threads",
        round_trip * 1000,
        threads,
    )
    return threads, round_trip


class _PerLoop:
    """The labelling path's state for one event loop.

    Attributes:
        writers: The queue of the loop's labelling writes (SQLite).
        threads: The worker threads its units of work share (PostgreSQL). A few, not the
            thread pool's 40: each thread that waits for a round trip lets go of the
            interpreter, and with 20 of them the others queued for it (a GIL convoy: 8.6 ms
            of CPU a label, with PostgreSQL mostly waiting on us): the fast path's
            ``threads`` (:func:`threads_for`).
        order: Which waiting unit of work gets the next of those threads: leases before
            answers, and answers on at most ``label_answer_threads`` of them (half, at least
            one: :class:`server.annotation.scheduling.LeasesFirst`); None: in arrival order.
    """

    def __init__(self, settings: Settings, threads: int) -> None:
        answers = settings.label_answer_threads or max(1, threads // 2)
        self.writers = asyncio.Lock()
        self.threads = anyio.CapacityLimiter(threads)
        self.order = (
            LeasesFirst(threads, settings.label_answer_max_wait, answer_slots=answers)
            if settings.label_leases_first
            else None
        )
        self._syncs: LoopSyncs | None = None

    def syncs_for(self, log: WalSync) -> LoopSyncs:
        """The loop's syncer for ``log`` (a forked child has a log of its own); called on
        the loop. The syncer holds the loop weakly: the map of loops is a weak one."""
        if self._syncs is None or self._syncs.log is not log:
            self._syncs = LoopSyncs(log, asyncio.get_running_loop())
        return self._syncs


class LoopSyncs:
    """The fsyncs that an event loop's durable commits wait for, taken by one thread.

    Each answer committed on the loop leaves a ticket (:class:`server.db.session.WalSync`);
    the thread syncs the log once for every ticket waiting when it starts, then wakes the loop
    once to settle all their futures. A worker thread per answer cost a thread-pool hop each
    and, at 20 annotators, a queue of threads taking turns on the interpreter to find their
    commit already synced. The thread ends when its loop has closed and nothing waits.
    """

    IDLE_CHECK_S = 5.0

    def __init__(self, log: WalSync, loop: asyncio.AbstractEventLoop) -> None:
        self.log, self._loop = log, weakref.ref(loop)
        self._ready = threading.Condition()
        self._waiting: list[tuple[int, asyncio.Future[None]]] = []
        self._thread = threading.Thread(target=self._run, name="recouple-wal-sync", daemon=True)
        self._thread.start()

    def wait(self, ticket: int) -> asyncio.Future[None]:
        """A future (of the running loop, this syncer's) settled once commit ``ticket`` is
        on disk."""
        future = asyncio.get_running_loop().create_future()
        with self._ready:
            self._waiting.append((ticket, future))
            self._ready.notify()
        return future

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._waiting:
                    if not self._ready.wait(self.IDLE_CHECK_S) and self._gone():
                        return
                batch, self._waiting = self._waiting, []
            error: BaseException | None = None
            try:
                self.log.sync(max(ticket for ticket, _ in batch))
            except BaseException as exc:  # each waiting answer fails with it
                error = exc
            loop = batch[0][1].get_loop()
            try:
                loop.call_soon_threadsafe(_settle, batch, error)
            except RuntimeError:  # the loop has closed: nobody waits any more
                return

    def _gone(self) -> bool:
        loop = self._loop()
        return loop is None or loop.is_closed()


def _settle(batch: list[tuple[int, asyncio.Future[None]]], error: BaseException | None) -> None:
    for _, future in batch:
        if future.done():  # its request was cancelled
            continue
        if error is None:
            future.set_result(None)
        else:
            future.set_exception(error)


async def _take(gate: WriteGate) -> None:
    """Wait for ``gate`` on a worker thread, for this loop's thread to hold (a thread lock
    may be released by another thread, an ``flock`` belongs to the process)."""
    taken: list[bool] = []

    def take() -> None:
        if gate.acquire(SQLITE_GATE_TIMEOUT):
            taken.append(True)

    try:
        await run_in_threadpool(take)  # not abandoned when cancelled: it returns first
    except BaseException:
        if taken:
            gate.release()
        raise
    if not taken:
        raise TimeoutError("the SQLite database stayed busy; try again")


def _parse(model: type[M], body: bytes) -> M | None:
    """``body`` as FastAPI reads a JSON body into ``model``, or None where it would refuse."""
    try:
        return model.model_validate(json.loads(body))
    except (ValueError, ValidationError):  # JSONDecodeError and UnicodeDecodeError included
        return None


def _label_route(scope: Scope) -> tuple[str, uuid.UUID] | None:
    """("next", project id) or ("answer", query id) for the two labelling POSTs over HTTP."""
    if scope["type"] != "http" or scope["method"] != "POST":
        return None
    for kind, pattern in (("next", _NEXT), ("answer", _ANSWER)):
        match = pattern.match(scope["path"])
        if match is not None:
            target = path_uuid(match[1])
            return None if target is None else (kind, target)
    return None
