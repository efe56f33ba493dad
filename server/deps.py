"""FastAPI wiring: the ``Annotated`` aliases routes depend on.

Dependencies that touch no database are ``async def``: FastAPI runs a plain ``def`` dependency
in its thread pool, and each such hop cost more than the dependency itself (a next-query
made six). Those that read the database stay ``def``, so a slow query never blocks the loop.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from server.config import Settings
from server.db.models import Annotator, Role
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
    """The token from ``Authorization: Bearer`` or, for <video> requests, the session cookie."""
    return bearer_of(request.headers.get("authorization", "")) or request.cookies.get(TOKEN_COOKIE)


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
