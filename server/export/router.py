"""Routes: export labels, project statistics."""

from __future__ import annotations

import re
import uuid
from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from server.db.base import utcnow
from server.deps import AdminDep, SessionDep, SettingsDep
from server.export import service
from server.export.repository import answered_rows, revisions_by_annotation
from server.export.stats import ProjectStats, project_stats
from server.projects.service import get_project

router = APIRouter(tags=["export"])


@router.get(
    "/projects/{project_id}/export",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}, "application/x-ndjson": {}}},
    },
)
def export_labels(
    project_id: uuid.UUID,
    session: SessionDep,
    settings: SettingsDep,
    admin: AdminDep,
    format: Literal["npz", "jsonl"] = Query(default="npz"),
) -> Response:
    """Labels as a recouple_core dataset (.npz; skips and both-bad dropped) or JSON Lines."""
    project = get_project(session, project_id, admin)
    rows = answered_rows(session, project.id)
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", project.name) + "-labels"
    if format == "jsonl":
        lines = list(service.jsonl_lines(rows, revisions_by_annotation(session, rows)))
        headers = {"Content-Disposition": f'attachment; filename="{stem}.jsonl"'}
        return StreamingResponse(iter(lines), media_type="application/x-ndjson", headers=headers)
    data = service.build_dataset(session, project, rows)
    content = service.dataset_bytes(data, settings.export_dir)
    headers = {"Content-Disposition": f'attachment; filename="{stem}.npz"'}
    return Response(content, media_type="application/octet-stream", headers=headers)


@router.get("/projects/{project_id}/stats", response_model=ProjectStats)
def read_stats(project_id: uuid.UUID, session: SessionDep, admin: AdminDep) -> ProjectStats:
    """Counts, labels per hour per annotator, tie rate and side bias (admin)."""
    project = get_project(session, project_id, admin)
    return project_stats(session, project.id, utcnow())
