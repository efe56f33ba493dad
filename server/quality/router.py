"""Routes: the quality report, quality settings, gold pairs (all admin)."""

from __future__ import annotations

import uuid

import numpy as np
from fastapi import APIRouter

from server.deps import AdminDep, SessionDep, SettingsDep
from server.projects.service import get_project
from server.quality import checks
from server.quality.gold import generate_gold
from server.quality.repository import gold_pairs
from server.quality.schemas import (
    GoldGenerate,
    GoldPairCreate,
    GoldPairList,
    GoldPairRead,
    QualityReport,
    QualitySettings,
)
from server.quality.service import quality_report

router = APIRouter(tags=["quality"])


@router.get("/projects/{project_id}/quality", response_model=QualityReport)
def read_quality(
    project_id: uuid.UUID, session: SessionDep, settings: SettingsDep, admin: AdminDep
) -> QualityReport:
    """Per-annotator agreement, side bias, speed, rationales, repeats and gold, with flags."""
    project = get_project(session, project_id, admin)
    return quality_report(session, project, settings.video_fps)


@router.get("/projects/{project_id}/quality-settings", response_model=QualitySettings)
def read_quality_settings(
    project_id: uuid.UUID, session: SessionDep, admin: AdminDep
) -> QualitySettings:
    """Gold and repeat rates, and whether flagged annotators' labels are left out (admin)."""
    project = get_project(session, project_id, admin)
    return checks.read_settings(session, project.id)


@router.put("/projects/{project_id}/quality-settings", response_model=QualitySettings)
def write_quality_settings(
    project_id: uuid.UUID, body: QualitySettings, session: SessionDep, admin: AdminDep
) -> QualitySettings:
    """Set the gold and repeat rates (each in [0, 1]) and the exclusion of flagged labels."""
    project = get_project(session, project_id, admin)
    checks.write_settings(session, project.id, body)
    return body


@router.post("/projects/{project_id}/gold-pairs", response_model=GoldPairRead, status_code=201)
def create_gold_pair(
    project_id: uuid.UUID, body: GoldPairCreate, session: SessionDep, admin: AdminDep
) -> GoldPairRead:
    """Mark one of the project's queries with its known answer; it becomes a gold check."""
    project = get_project(session, project_id, admin)
    return checks.gold_read(checks.mark_gold(session, project, body))


@router.post(
    "/projects/{project_id}/gold-pairs/generate", response_model=GoldPairList, status_code=201
)
def generate_gold_pairs(
    project_id: uuid.UUID, body: GoldGenerate, session: SessionDep, admin: AdminDep
) -> GoldPairList:
    """Make gold pairs of segments far apart in ground-truth return (``meta.rewards``)."""
    project = get_project(session, project_id, admin)
    made = generate_gold(session, project, body, np.random.default_rng(body.seed))
    items = [checks.gold_read(g) for g in made]
    return GoldPairList(items=items, total=len(items))


@router.get("/projects/{project_id}/gold-pairs", response_model=GoldPairList)
def list_gold_pairs(project_id: uuid.UUID, session: SessionDep, admin: AdminDep) -> GoldPairList:
    """The project's gold pairs and their answers (admin)."""
    project = get_project(session, project_id, admin)
    items = [checks.gold_read(g) for g in gold_pairs(session, project.id)]
    return GoldPairList(items=items, total=len(items))
