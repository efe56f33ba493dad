"""FastAPI wiring: the ``Annotated`` aliases routes depend on.

Dependencies that touch no database are ``async def``: FastAPI runs a plain ``def`` dependency
in its thread pool, and each such hop cost more than the dependency itself (a next-query
made six). Those that read the database stay ``def``, so a slow query never blocks the loop.
"""

from __future__ import annotations

import random
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.requests import cookie_parser

from server.config import Settings
from server.db.models import Annotator, Role
from server.db.prepared import ByKey
from server.db.session import unit_of_work
from server.errors import Forbidden, Unauthorized
from server.projects.repository import annotator_by_token_hash
from server.security import bearer_of, hash_token

TOKEN_COOKIE = "recouple_token"


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was built with."""
    settings: Settings = request.app.state.settings
    return settings


def get_session(request: Request) -> Iterator[Session]:
    """One unit of work per request: commit on success, then send the queued jobs."""
    state = request.app.state
    read_only = request.method in ("GET", "HEAD")
    with unit_of_work(state.sessionmaker, state.dispatcher, read_only=read_only) as session:
        yield session


def get_read_session(request: Request) -> Iterator[Session]:
    """A read-only unit of work: it never takes SQLite's write lock."""
    state = request.app.state
    with unit_of_work(state.sessionmaker, state.dispatcher, read_only=True) as session:
        yield session


async def get_units_of_work(request: Request) -> Callable[[], AbstractContextManager[Session]]:
    """Fresh units of work, for a request that commits in several transactions."""
    state = request.app.state
    return lambda: unit_of_work(state.sessionmaker, state.dispatcher)


async def get_rng(request: Request) -> random.Random:
    """The app's generator for side randomisation (seeded by ``RECOUPLE_SEED`` in tests)."""
    rng: random.Random = request.app.state.rng
    return rng


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
# scope="function": commit before the response is sent, so an acknowledged write is durable
# and a failing commit still becomes an error response.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]
ReadSessionDep = Annotated[Session, Depends(get_read_session, scope="function")]
UnitsOfWorkDep = Annotated[
    Callable[[], AbstractContextManager[Session]], Depends(get_units_of_work)
]
RngDep = Annotated[random.Random, Depends(get_rng)]


def bearer_token(request: Request) -> str | None:
    """The token from ``Authorization: Bearer`` or, for the page and its <video> requests, the
    session cookie."""
    return token_of(request.headers)


def token_of(headers: Headers) -> str | None:
    """:func:`bearer_token` from the request's headers alone (the fast paths' ASGI scope)."""
    bearer = bearer_of(headers.get("authorization", ""))
    return bearer or cookie_parser(headers.get("cookie", "")).get(TOKEN_COOKIE)


def get_current_annotator(request: Request, session: SessionDep) -> Annotator:
    """The token holder making the request; 401 without a valid token."""
    return _token_holder(request, session)


def get_current_reader(request: Request, session: ReadSessionDep) -> Annotator:
    """The token holder, read in a read-only session (routes that write in their own units)."""
    return _token_holder(request, session)


def _token_holder(request: Request, session: Session) -> Annotator:
    token = bearer_token(request)
    if not token:
        raise Unauthorized("missing token: send 'Authorization: Bearer <token>' or sign in")
    annotator = annotator_by_token_hash(session, hash_token(token))
    if annotator is None:
        raise Unauthorized("unknown token")
    return annotator


CurrentAnnotator = Annotated[Annotator, Depends(get_current_annotator)]

T = TypeVar("T")


class KnownTokens:
    """Token digests recently found to name an annotator: digest -> annotator id, each kept
    ``ttl`` seconds, at most ``capacity`` (the oldest go first).

    Only for answering 401 before the body is validated without a database round trip:
    :func:`as_caller` loads the annotator again in its unit of work, so a removed annotator
    is refused there however fresh the entry.
    """

    def __init__(self, ttl: float = 30.0, capacity: int = 4096) -> None:
        self.ttl, self.capacity = ttl, capacity
        self._ids: OrderedDict[str, tuple[uuid.UUID, float]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, digest: str) -> uuid.UUID | None:
        with self._lock:
            found = self._ids.get(digest)
            if found is None or found[1] <= time.monotonic():
                return None
            return found[0]

    def put(self, digest: str, annotator_id: uuid.UUID) -> None:
        with self._lock:
            self._ids[digest] = (annotator_id, time.monotonic() + self.ttl)
            self._ids.move_to_end(digest)
            while len(self._ids) > self.capacity:
                self._ids.popitem(last=False)


async def get_caller_id(request: Request) -> uuid.UUID:
    """The id of the token's holder; 401 without a valid token (a thread-pool hop and a
    read-only lookup only for a token not seen in the last ``KnownTokens.ttl`` seconds)."""
    token = bearer_token(request)
    if not token:
        raise Unauthorized("missing token: send 'Authorization: Bearer <token>' or sign in")
    digest, known = hash_token(token), request.app.state.known_tokens
    annotator_id = known.get(digest)
    if annotator_id is None:
        annotator_id = await run_in_threadpool(holder_of, request.app.state, digest)
        if annotator_id is None:
            raise Unauthorized("unknown token")
        known.put(digest, annotator_id)
    return annotator_id


def holder_of(state: Any, digest: str) -> uuid.UUID | None:
    """The id of the annotator whose token has this digest, read without the write lock
    (``state``: the app's)."""
    with unit_of_work(state.sessionmaker, state.dispatcher, read_only=True) as session:
        annotator = annotator_by_token_hash(session, digest)
        return None if annotator is None else annotator.id


CallerIdDep = Annotated[uuid.UUID, Depends(get_caller_id)]


async def as_caller(
    request: Request,
    caller_id: uuid.UUID,
    work: Callable[[Session, Annotator], T],
    *,
    durable: bool = True,
) -> T:
    """``work(session, caller)`` in one unit of work on one worker thread, for the routes every
    label takes: ``SessionDep`` with ``CurrentAnnotator`` cost four thread-pool hops (the
    session's entry and exit, the token, the route). The caller (from :func:`get_caller_id`,
    which already answered 401 for a bad token) is loaded in the unit of work, and the commit
    comes before the response, as with ``SessionDep``. ``durable``: see
    :func:`server.db.session.unit_of_work`.

    A ``work`` with a ``prefetch(session, caller_id)`` method has it run first, in the same
    unit of work, before the caller is looked up: it may read the caller together with what
    the work needs in one statement, which leaves the caller in the session for the lookup
    (the lease does: :class:`server.annotation.router.LeaseWork`)."""

    return await run_in_threadpool(run_as_caller, request.app.state, caller_id, work, durable)


_ANNOTATOR = ByKey(Annotator)  # Session.get, without the ORM's per-call cost


def run_as_caller(
    state: Any, caller_id: uuid.UUID, work: Callable[[Session, Annotator], T], durable: bool
) -> T:
    """:func:`as_caller`'s unit of work, on the calling thread (``state``: the app's)."""
    units = unit_of_work(state.sessionmaker, state.dispatcher, durable=durable)
    with units as session:
        prefetch = getattr(work, "prefetch", None)
        if prefetch is not None:
            prefetch(session, caller_id)
        caller = _ANNOTATOR.get(session, caller_id)
        if caller is None:  # removed since its token was last seen
            raise Unauthorized("unknown token")
        return work(session, caller)


def _admin_only(annotator: Annotator) -> Annotator:
    if annotator.role is not Role.ADMIN:
        raise Forbidden("this needs an admin token")
    return annotator


async def require_admin(annotator: CurrentAnnotator) -> Annotator:
    """The caller, who must hold an admin token."""
    return _admin_only(annotator)


AdminDep = Annotated[Annotator, Depends(require_admin)]


async def require_reading_admin(
    annotator: Annotated[Annotator, Depends(get_current_reader)],
) -> Annotator:
    """An admin caller, looked up without taking the write lock."""
    return _admin_only(annotator)


ReadingAdminDep = Annotated[Annotator, Depends(require_reading_admin)]
