"""FastAPI wiring: the ``Annotated`` aliases routes depend on."""

from __future__ import annotations

import random
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from server.config import Settings
from server.db.models import Annotator, Role
from server.db.session import unit_of_work
from server.errors import Forbidden, Unauthorized
from server.projects.repository import annotator_by_token_hash
from server.security import hash_token

TOKEN_COOKIE = "recouple_token"


def get_app_settings(request: Request) -> Settings:
    """The settings the app was built with."""
    settings: Settings = request.app.state.settings
    return settings


def get_session(request: Request) -> Iterator[Session]:
    """One unit of work per request: commit on success, then send the queued jobs."""
    state = request.app.state
    read_only = request.method in ("GET", "HEAD")
    with unit_of_work(state.sessionmaker, state.dispatcher, read_only=read_only) as session:
        yield session


def get_rng(request: Request) -> random.Random:
    """The app's generator for side randomisation (seeded by ``RECOUPLE_SEED`` in tests)."""
    rng: random.Random = request.app.state.rng
    return rng


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
# scope="function": commit before the response is sent, so an acknowledged write is durable
# and a failing commit still becomes an error response.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]
RngDep = Annotated[random.Random, Depends(get_rng)]


def bearer_token(request: Request) -> str | None:
    """The token from ``Authorization: Bearer`` or, for <video> requests, the session cookie."""
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.cookies.get(TOKEN_COOKIE)


def get_current_annotator(request: Request, session: SessionDep) -> Annotator:
    """The token holder making the request; 401 without a valid token."""
    token = bearer_token(request)
    if not token:
        raise Unauthorized("missing token: send 'Authorization: Bearer <token>' or sign in")
    annotator = annotator_by_token_hash(session, hash_token(token))
    if annotator is None:
        raise Unauthorized("unknown token")
    return annotator


CurrentAnnotator = Annotated[Annotator, Depends(get_current_annotator)]


def require_admin(annotator: CurrentAnnotator) -> Annotator:
    """The caller, who must hold an admin token."""
    if annotator.role is not Role.ADMIN:
        raise Forbidden("this needs an admin token")
    return annotator


AdminDep = Annotated[Annotator, Depends(require_admin)]
