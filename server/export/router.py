"""Routes: export labels, project statistics."""

from __future__ import annotations

import re
import uuid
from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from recouple_core.dataset import PreferenceData
from server.db.base import utcnow
from server.deps import AdminDep, SessionDep, SettingsDep
from server.errors import InvalidInput
from server.export import service
from server.export.formats import imitation_bytes, parquet_bytes
from server.export.repository import answered_rows, revisions_by_annotation
from server.export.stats import ProjectStats, project_stats
from server.projects.service import get_project
from server.quality.exclusion import label_filter

router = APIRouter(tags=["export"])


MEDIA_TYPES = {
    "npz": ("application/octet-stream", "npz"),
    "parquet": ("application/vnd.apache.parquet", "parquet"),
    "imitation": ("application/octet-stream", "pkl"),
}
MEDIA_TYPES_LISTED = sorted({media for media, _ in MEDIA_TYPES.values()})


@router.get(
    "/projects/{project_id}/export",
    response_class=Response,
    responses={
        200: {"content": {media: {} for media in (*MEDIA_TYPES_LISTED, "application/x-ndjson")}},
    },
)
def export_labels(
    project_id: uuid.UUID,
    session: SessionDep,
    settings: SettingsDep,
    admin: AdminDep,
    format: Literal["npz", "jsonl", "parquet", "imitation"] = Query(default="npz"),
) -> Response:
    """Labels as a recouple_core dataset (.npz), JSON Lines, Hugging Face Parquet or imitation."""
    project = get_project(session, project_id, admin)
    keep = label_filter(session, project, settings.video_fps)
    rows = [r for r in answered_rows(session, project.id) if keep.keeps(r.annotation)]
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", project.name) + "-labels"
    if format == "jsonl":
        lines = list(service.jsonl_lines(rows, revisions_by_annotation(session, rows)))
        headers = {"Content-Disposition": f'attachment; filename="{stem}.jsonl"'}
        return StreamingResponse(iter(lines), media_type="application/x-ndjson", headers=headers)
    data = service.build_dataset(session, project, rows, keep.excluded_annotators)
    if format == "parquet":
        content = parquet_bytes(data)
    elif format == "imitation":
        content = imitation_file(data)
    else:
        content = service.dataset_bytes(data, settings.export_dir)
    media_type, suffix = MEDIA_TYPES[format]
    headers = {"Content-Disposition": f'attachment; filename="{stem}.{suffix}"'}
    return Response(content, media_type=media_type, headers=headers)


def imitation_file(data: PreferenceData) -> bytes:
    """The imitation pickle; 422 when the project's segments are too short for it."""
    try:
        return imitation_bytes(data)
    except ValueError as exc:
        raise InvalidInput("format", str(exc)) from exc


@router.get("/projects/{project_id}/stats", response_model=ProjectStats)
def read_stats(project_id: uuid.UUID, session: SessionDep, admin: AdminDep) -> ProjectStats:
    """Counts, labels per hour per annotator, tie rate and side bias (admin)."""
    project = get_project(session, project_id, admin)
    return project_stats(session, project.id, utcnow())
