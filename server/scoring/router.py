"""Routes: score trajectories with a project's active model; create scoring API keys."""

from __future__ import annotations

import threading
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from server.deps import AdminDep, ReadSessionDep, SessionDep, SettingsDep, bearer_token
from server.projects.service import get_project
from server.scoring import decoding, service
from server.scoring.cache import ScorerCache
from server.scoring.schemas import ScoreRequest, ScoreResponse, ScoringKeyCreate, ScoringKeyCreated
from server.trajectories.router import read_limited_body

router = APIRouter(tags=["scoring"])
_CACHE_LOCK = threading.Lock()

SCORE_DOC = {
    "requestBody": {
        "content": {
            "application/json": {"schema": ScoreRequest.model_json_schema()},
            "application/x-npz": {"schema": {"type": "string", "format": "binary"}},
            decoding.FLOAT32_TYPE: {"schema": {"type": "string", "format": "binary"}},
        },
        "required": True,
    }
}


def get_scorer_cache(request: Request, settings: SettingsDep) -> ScorerCache:
    """The app's scorer cache (created on first use)."""
    state = request.app.state
    with _CACHE_LOCK:
        if getattr(state, "scorer_cache", None) is None:
            state.scorer_cache = ScorerCache(settings.data_dir)
    cache: ScorerCache = state.scorer_cache
    return cache


CacheDep = Annotated[ScorerCache, Depends(get_scorer_cache)]


@router.post("/projects/{project_id}/score", response_model=ScoreResponse, openapi_extra=SCORE_DOC)
async def score_trajectories(
    project_id: uuid.UUID,
    request: Request,
    session: ReadSessionDep,
    settings: SettingsDep,
    cache: CacheDep,
) -> ScoreResponse:
    """Per-step rewards and returns (and, with a rationale, their parts) with the active model."""
    # The key is checked before the body is read: an unknown caller costs no memory.
    project = await run_in_threadpool(service.authorise, session, bearer_token(request), project_id)
    content = await read_limited_body(request, settings.max_upload_bytes)
    rationale = request.query_params.get("rationale")

    def work() -> ScoreResponse:
        given = decoding.decode(content, request.headers, project, settings.max_decoded_bytes)
        service.validate(given.items, project, settings.max_trajectory_steps)
        version = service.active_model(session, project)
        return service.score(
            cache, version, project, given.items, given.rationale or rationale, given.task_text
        )

    return await run_in_threadpool(work)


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
