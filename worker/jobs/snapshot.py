"""A project's labels frozen for one run: the pairs, their ids and hash, the held-out split.

The pairs are in content order (:data:`LABEL_ORDER`: the segments' trajectory contents and
spans, then when the answer was given), never in the order of random ids, so the same labels
make the same training set, and a seeded run the same model, whatever ids the rows drew and
whatever order the queries were served in.

The held-out split is a pure function of each label's pair content (:func:`pair_key`: the two
segments' trajectory content hashes and spans, unordered), so every run of a project holds out
the same labels (those it has), and a new model and the active one are compared on labels
neither was trained on; two projects holding the same labels hold out the same ones; and every
answer to one pair (several annotators, a pair asked again) falls on the same side, so a
held-out pair was never trained on under another annotator's answer. (Until 2026-12, the split
was by annotation id: a project's earlier versions may have been trained on labels that the
content split now holds out.)
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session, aliased

from recouple_core.dataset import PreferenceData
from server.config import get_settings
from server.db.models import Annotation, Choice, Project, Query, Segment, Trajectory
from server.db.quality_models import RepeatCheck
from server.labels import labelled_dataset, trajectory_arrays
from server.quality.exclusion import label_filter
from server.quality.repository import quality_settings
from server.quality.service import flagged_annotators

LABELLED = (Choice.LEFT, Choice.RIGHT, Choice.EQUAL)


class SnapshotError(ValueError):
    """The project's labels cannot make a training set (a domain error: not retried)."""


@dataclass(frozen=True)
class LabelSnapshot:
    """The labelled pairs split into training and held-out parts, with their record."""

    train: PreferenceData
    holdout: PreferenceData | None
    record: dict[str, Any]


def pair_key(a: tuple[str, int, int], b: tuple[str, int, int]) -> str:
    """The unordered pair's content key, from each segment's (trajectory content hash, start,
    end): the same for (a, b) and (b, a), whatever ids the rows drew."""
    first, second = sorted((a, b))
    return f"{first[0]}:{first[1]}:{first[2]}|{second[0]}:{second[1]}:{second[2]}"


def is_held_out(key: str, fraction: float) -> bool:
    """Whether a label of the pair with content ``key`` (:func:`pair_key`) belongs to the
    held-out share (stable across runs and projects)."""
    bucket = int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) % 10_000
    return bucket < round(fraction * 10_000)


def count_labels(session: Session, project_id: uuid.UUID, fps: int | None = None) -> int:
    """Answers of the project that enter training (left, right, equal): what
    :func:`take_snapshot` would count now, so label triggers count only labels that train.

    Repeat checks are left out by SQL; flagged annotators' labels too when the project
    excludes them (then the quality report is computed, clips judged at ``fps``).
    """
    project = session.get(Project, project_id)
    if project is None:
        return 0
    stmt = (
        sa.select(sa.func.count())
        .select_from(Annotation)
        .join(Query, Query.id == Annotation.query_id)
        .where(
            Query.project_id == project_id,
            Annotation.choice.in_(LABELLED),
            Query.id.not_in(sa.select(RepeatCheck.query_id)),
        )
    )
    settings = quality_settings(session, project_id)
    if settings is not None and settings.exclude_flagged:
        flagged = flagged_annotators(session, project, fps or get_settings().video_fps)
        if flagged:
            stmt = stmt.where(Annotation.annotator_id.not_in(flagged))
    return int(session.scalar(stmt) or 0)


_SEG_A, _SEG_B = aliased(Segment), aliased(Segment)
_TRAJ_A, _TRAJ_B = aliased(Trajectory), aliased(Trajectory)

LABEL_ORDER = (
    # the pair's content: each segment's trajectory (its content hash) and span, A then B
    _TRAJ_A.content_hash,
    _SEG_A.start,
    _SEG_A.end,
    _TRAJ_B.content_hash,
    _SEG_B.start,
    _SEG_B.end,
    # one pair answered more than once (several annotators): by time, then the answer itself
    Annotation.answered_at,
    Query.created_at,
    Annotation.choice,
    Annotation.rationale,
    Annotation.id,  # only rows equal in everything above: the same training pair
)
"""The order of a snapshot's labels: by content and time, the random ids last."""


def _label_rows(session: Session, project_id: uuid.UUID) -> list[Any]:
    stmt = (
        sa.select(Annotation, _SEG_A, _SEG_B, _TRAJ_A.content_hash, _TRAJ_B.content_hash)
        .join(Query, Query.id == Annotation.query_id)
        .join(_SEG_A, _SEG_A.id == Query.segment_a_id)
        .join(_SEG_B, _SEG_B.id == Query.segment_b_id)
        .join(_TRAJ_A, _TRAJ_A.id == _SEG_A.trajectory_id)
        .join(_TRAJ_B, _TRAJ_B.id == _SEG_B.trajectory_id)
        .where(Query.project_id == project_id, Annotation.choice.in_(LABELLED))
        .order_by(*LABEL_ORDER)
    )
    return list(session.execute(stmt).all())


def take_snapshot(
    session: Session, project_id: uuid.UUID, holdout_fraction: float, fps: int | None = None
) -> LabelSnapshot:
    """Read the project's labels now and split them (raises :class:`SnapshotError`).

    Left out, though stored: repeat checks, and flagged annotators' labels when the project
    excludes them (flags judge clips at ``fps``, the service's video rate by default).
    """
    project = session.get(Project, project_id)
    if project is None:
        raise SnapshotError(f"project {project_id} does not exist")
    keep = label_filter(session, project, fps or get_settings().video_fps)
    rows = [r for r in _label_rows(session, project_id) if keep.keeps(r[0])]
    held = [
        is_held_out(
            pair_key((r[3], r[1].start, r[1].end), (r[4], r[2].start, r[2].end)), holdout_fraction
        )
        for r in rows
    ]
    train_rows = [r for r, h in zip(rows, held, strict=True) if not h]
    if not train_rows:
        raise SnapshotError(f"project has {len(rows)} labels, none left to train on")
    arrays = trajectory_arrays(session, {s.trajectory_id for r in rows for s in r[1:3]})
    hold_rows = [r for r, h in zip(rows, held, strict=True) if h]
    ids = [str(r[0].id) for r in rows]
    digest = hashlib.sha256()
    for r in rows:
        a = r[0]
        digest.update(f"{a.id}:{a.choice}:{a.presented_order}:{a.rationale}\n".encode())
    record = {
        "count": len(rows),
        "hash": digest.hexdigest(),
        "annotation_ids": ids,
        "holdout_ids": [str(r[0].id) for r in hold_rows],
        "n_train": len(train_rows),
        "n_holdout": len(hold_rows),
        "holdout_fraction": holdout_fraction,
        "holdout_split": "pair-content",
        "excluded_annotators": sorted(str(a) for a in keep.excluded_annotators),
    }
    train = _dataset(project, train_rows, arrays)
    holdout = _dataset(project, hold_rows, arrays) if hold_rows else None
    return LabelSnapshot(train, holdout, record)


def _dataset(
    project: Project, rows: Sequence[Any], arrays: dict[uuid.UUID, dict[str, np.ndarray]]
) -> PreferenceData:
    pairs = [(r[0], r[1], r[2]) for r in rows]
    meta = {"project_id": str(project.id), "annotation_ids": [str(a.id) for a, _, _ in pairs]}
    return labelled_dataset(project, pairs, arrays, meta)
