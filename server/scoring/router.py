"""Routes: score trajectories with a project's active model; create scoring API keys."""

from __future__ import annotations

import threading
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from server.deps import AdminDep, ReadSessionDep, SessionDep, SettingsDep, bearer_token
from server.openapi import inline_json_schema
from server.projects.service import get_project
from server.scoring import decoding, service
from server.scoring.cache import ScorerCache
from server.scoring.grants import GrantCache
from server.scoring.schemas import ScoreRequest, ScoreResponse, ScoringKeyCreate, ScoringKeyCreated
from server.security import hash_token
from server.trajectories.router import read_limited_body

router = APIRouter(tags=["scoring"])
_CACHE_LOCK = threading.Lock()

SCORE_DOC = {
    "requestBody": {
        "content": {
            "application/json": {"schema": inline_json_schema(ScoreRequest)},
            "application/x-npz": {"schema": {"type": "string", "format": "binary"}},
            decoding.FLOAT32_TYPE: {"schema": {"type": "string", "format": "binary"}},
        },
        "required": True,
    }
}


async def get_scorer_cache(request: Request, settings: SettingsDep) -> ScorerCache:
    """The app's scorer cache (created on first use)."""
    state = request.app.state
    with _CACHE_LOCK:
        if getattr(state, "scorer_cache", None) is None:
            state.scorer_cache = ScorerCache(settings.data_dir)
    cache: ScorerCache = state.scorer_cache
    return cache


async def get_grants(request: Request) -> GrantCache:
    """The app's scoring grants."""
    grants: GrantCache = request.app.state.scoring_grants
    return grants


CacheDep = Annotated[ScorerCache, Depends(get_scorer_cache)]
GrantsDep = Annotated[GrantCache, Depends(get_grants)]


@router.post("/projects/{project_id}/score", response_model=ScoreResponse, openapi_extra=SCORE_DOC)
async def score_trajectories(
    project_id: uuid.UUID,
    request: Request,
    session: ReadSessionDep,
    settings: SettingsDep,
    cache: CacheDep,
    grants: GrantsDep,
    rationale: str | None = Query(
        default=None, max_length=2000, description="decompose every return along this reason"
    ),
    ensemble_std: bool = Query(
        default=False,
        description="also return each trajectory's std over the active version's bootstrap "
        "ensemble members (step_std, total_std); 422 when the version has none",
    ),
) -> Response:
    """Per-step rewards and returns (and, with a rationale, their parts) with the active model;
    with ``ensemble_std``, the ensemble members' spread of both."""
    # The key is checked before the body is read: an unknown caller costs no memory.
    token = bearer_token(request)
    grant = grants.get(hash_token(token), project_id) if token else None
    if grant is None:
        grant = await run_in_threadpool(service.grant, session, token, project_id, grants)
    content = await read_limited_body(request, settings.max_upload_bytes)

    # Refused before the body is decoded: the version's members are known from the grant.
    members = service.ensemble_checkpoints(grant.version) if ensemble_std else []

    def work() -> bytes:
        return service.answer(content, request.headers, grant, settings, cache, rationale, members)

    # Built by the service from the model's arrays: sent without a second validation pass.
    return Response(await run_in_threadpool(work), media_type="application/json")


@router.post(
    "/projects/{project_id}/scoring-keys", response_model=ScoringKeyCreated, status_code=201
)
def create_scoring_key(
    project_id: uuid.UUID, body: ScoringKeyCreate, session: SessionDep, admin: AdminDep
) -> ScoringKeyCreated:
    """A new API key for the project's scoring endpoint; the key is shown only now (admin)."""
    project = get_project(session, project_id, admin)
    row, key = service.create_key(session, project, body.name)
    return ScoringKeyCreated(id=row.id, project_id=project.id, name=row.name, key=key)
