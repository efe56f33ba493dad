"""Turning stored answers into a ``recouple_core`` dataset and into JSON Lines."""

from __future__ import annotations

import json
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from recouple_core.dataset import PreferenceData
from server.db.models import (
    Choice,
    PresentedOrder,
    Project,
    Segment,
)
from server.errors import Conflict
from server.export.repository import LabelRow
from server.trajectories.blobs import unpack
from server.trajectories.repository import arrays_of


def label_for(choice: Choice, order: PresentedOrder) -> float | None:
    """The dataset label (1: A preferred, 0: B, 0.5: equal) or None for skip / both bad."""
    if choice is Choice.EQUAL:
        return 0.5
    if choice not in (Choice.LEFT, Choice.RIGHT):
        return None
    left_is_a = order is PresentedOrder.AB
    return 1.0 if (choice is Choice.LEFT) == left_is_a else 0.0


def jsonl_lines(rows: Sequence[LabelRow]) -> Iterator[str]:
    """One JSON object per answer, skips and "both bad" included."""
    for r in rows:
        a = r.annotation
        assert a.choice is not None
        record = {
            "annotation_id": str(a.id),
            "query_id": str(r.query.id),
            "annotator_id": str(a.annotator_id),
            "annotator": r.annotator_name,
            "choice": a.choice.value,
            "label": label_for(a.choice, a.presented_order),
            "presented_order": a.presented_order.value,
            "rationale": a.rationale,
            "segment_a": _segment_json(r.seg_a, r.hash_a),
            "segment_b": _segment_json(r.seg_b, r.hash_b),
            "sampler": r.query.sampler,
            "shown_at": _iso(a.shown_at),
            "answered_at": _iso(a.answered_at),
            "replays": a.replays,
        }
        yield json.dumps(record) + "\n"


def _segment_json(segment: Segment, content_hash: str) -> dict[str, Any]:
    return {
        "trajectory_id": str(segment.trajectory_id),
        "content_hash": content_hash,
        "start": segment.start,
        "end": segment.end,
    }


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value is not None else None


def build_dataset(session: Session, project: Project, rows: Sequence[LabelRow]) -> PreferenceData:
    """The labelled pairs (left/right/equal) as a validated ``PreferenceData``."""
    kept = [r for r in rows if r.annotation.choice is not None and _label(r) is not None]
    if not kept:
        raise Conflict("project_id: no left/right/equal answers to export yet")
    arrays = _trajectory_arrays(
        session, {s.trajectory_id for r in kept for s in (r.seg_a, r.seg_b)}
    )

    def cut(segment: Segment, key: str) -> np.ndarray:
        return arrays[segment.trajectory_id][key][segment.start : segment.end]

    dropped = {
        c.value: sum(r.annotation.choice is c for r in rows) for c in (Choice.SKIP, Choice.BOTH_BAD)
    }
    return PreferenceData(
        obs_a=np.stack([cut(r.seg_a, "obs") for r in kept]),
        act_a=np.stack([cut(r.seg_a, "actions") for r in kept]),
        obs_b=np.stack([cut(r.seg_b, "obs") for r in kept]),
        act_b=np.stack([cut(r.seg_b, "actions") for r in kept]),
        label=np.array([_label(r) for r in kept], dtype=np.float32),
        task_id=np.zeros(len(kept), dtype=np.int64),
        task_texts=(project.task_text,),
        task_names=(project.name,),
        rationale=np.array([r.annotation.rationale for r in kept], dtype=str),
        meta={
            "source": "recouple-studio",
            "project_id": str(project.id),
            "annotation_ids": [str(r.annotation.id) for r in kept],
            "annotator_ids": [str(r.annotation.annotator_id) for r in kept],
            "dropped": dropped,
        },
    )


def _label(row: LabelRow) -> float | None:
    choice = row.annotation.choice
    return None if choice is None else label_for(choice, row.annotation.presented_order)


def _trajectory_arrays(
    session: Session, ids: set[uuid.UUID]
) -> dict[uuid.UUID, dict[str, np.ndarray]]:
    return {traj_id: unpack(blob) for traj_id, blob in arrays_of(session, ids).items()}


def dataset_bytes(data: PreferenceData, export_dir: Path) -> bytes:
    """The dataset file's bytes (written through ``PreferenceData.save``, then removed)."""
    export_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=export_dir) as tmp:
        path = data.save(Path(tmp) / "labels.npz")
        return path.read_bytes()
