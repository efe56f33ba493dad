"""Routes: upload and list trajectories, serve their videos (HTTP range requests)."""

from __future__ import annotations

import uuid

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import FormData, UploadFile
from starlette.types import Message

from server.config import Settings
from server.db.models import Project, RenderStatus
from server.deps import AdminDep, CurrentAnnotator, SessionDep, SettingsDep
from server.errors import InvalidInput, NotFound, PayloadTooLarge
from server.projects.service import get_project
from server.rendering import video_path
from server.trajectories import service
from server.trajectories.arrays import TrajectoryArrays
from server.trajectories.schemas import (
    TrajectoryList,
    TrajectoryRead,
    TrajectoryUpload,
    UploadResult,
)

router = APIRouter(tags=["trajectories"])

UPLOAD_DOC = {
    "requestBody": {
        "content": {
            "application/json": {"schema": TrajectoryUpload.model_json_schema()},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        "files": {"type": "array", "items": {"type": "string", "format": "binary"}},
                        "source": {"type": "string"},
                    },
                    "required": ["files"],
                }
            },
        },
        "required": True,
    }
}


async def read_limited_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it exceeds ``limit`` bytes."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise PayloadTooLarge(f"body: {declared} bytes exceeds the upload limit of {limit}")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(f"body: more than the upload limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def _form_of(request: Request, body: bytes) -> FormData:
    """Parse a multipart body that was already read, through a replaying ``receive``."""
    sent = False

    async def receive() -> Message:
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return await Request(request.scope, receive).form()


async def _parse(
    request: Request, body: bytes, project: Project, settings: Settings
) -> list[TrajectoryArrays]:
    max_steps, max_decoded_bytes = settings.max_trajectory_steps, settings.max_decoded_bytes
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("application/json"):
        return await run_in_threadpool(service.parse_json_upload, body, project, max_steps)
    if content_type.startswith("multipart/form-data"):
        form = await _form_of(request, body)
        files = [
            (f.filename or "upload.npz", await f.read())
            for f in form.getlist("files")
            if isinstance(f, UploadFile)
        ]
        source = form.get("source")
        await form.close()
        source_text = source if isinstance(source, str) and source else "upload"
        return await run_in_threadpool(
            service.parse_npz_upload, files, source_text, project, max_steps, max_decoded_bytes
        )
    raise InvalidInput("content-type", "send application/json or multipart/form-data")


@router.post(
    "/projects/{project_id}/trajectories",
    response_model=UploadResult,
    status_code=201,
    openapi_extra=UPLOAD_DOC,
)
async def upload_trajectories(
    project_id: uuid.UUID,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    admin: AdminDep,
) -> UploadResult:
    """Upload trajectories as JSON or as .npz files (admin); renders are queued."""
    project = await run_in_threadpool(get_project, session, project_id, admin)
    body = await read_limited_body(request, settings.max_upload_bytes)
    items = await _parse(request, body, project, settings)
    created, duplicates = await run_in_threadpool(
        service.store_trajectories, session, settings, project, items
    )
    return UploadResult(
        created=[TrajectoryRead.model_validate(t) for t in created], duplicates=duplicates
    )


@router.get("/projects/{project_id}/trajectories", response_model=TrajectoryList)
def list_trajectories(
    project_id: uuid.UUID, session: SessionDep, admin: AdminDep
) -> TrajectoryList:
    """A project's trajectories with their render status (admin)."""
    project = get_project(session, project_id, admin)
    items = [
        TrajectoryRead.model_validate(t) for t in service.list_trajectories(session, project.id)
    ]
    return TrajectoryList(items=items, total=len(items))


@router.get(
    "/trajectories/{trajectory_id}/video",
    response_class=FileResponse,
    responses={200: {"content": {"video/mp4": {}}}, 206: {"description": "a byte range"}},
)
def read_video(
    trajectory_id: uuid.UUID, session: SessionDep, settings: SettingsDep, caller: CurrentAnnotator
) -> FileResponse:
    """The trajectory's H.264 MP4; supports ``Range`` requests."""
    traj = service.get_trajectory(session, trajectory_id)
    get_project(session, traj.project_id, caller)
    if traj.render_status is not RenderStatus.READY or traj.video_hash is None:
        raise NotFound(f"trajectory_id: the video of {trajectory_id} is {traj.render_status}")
    path = video_path(settings, traj.video_hash)
    if not path.is_file():
        raise NotFound(f"trajectory_id: the video file of {trajectory_id} is missing")
    headers = {"Cache-Control": "private, max-age=3600"}
    return FileResponse(path, media_type="video/mp4", headers=headers)
