"""Turning stored answers into a ``recouple_core`` dataset and into JSON Lines."""

from __future__ import annotations

import json
import tempfile
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from recouple_core.dataset import PreferenceData
from server.db.models import AnnotationRevision, Choice, PresentedOrder, Project, Segment
from server.errors import InvalidInput
from server.export.repository import LabelRow
from server.labels import label_for, labelled_dataset, trajectory_arrays


def jsonl_lines(
    rows: Sequence[LabelRow], revisions: Mapping[uuid.UUID, Sequence[AnnotationRevision]]
) -> Iterator[str]:
    """One JSON object per answer (the latest), skips and "both bad" included.

    ``revisions`` lists, per annotation, the answers it replaced (oldest first).
    """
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
            "revisions": [_revision_json(v, a.presented_order) for v in revisions.get(a.id, [])],
        }
        yield json.dumps(record) + "\n"


def _revision_json(rev: AnnotationRevision, order: PresentedOrder) -> dict[str, Any]:
    return {
        "choice": rev.choice.value,
        "label": label_for(rev.choice, order),
        "rationale": rev.rationale,
        "answered_at": _iso(rev.answered_at),
        "revised_at": _iso(rev.revised_at),
    }


def _segment_json(segment: Segment, content_hash: str) -> dict[str, Any]:
    return {
        "trajectory_id": str(segment.trajectory_id),
        "content_hash": content_hash,
        "start": segment.start,
        "end": segment.end,
    }


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value is not None else None


def build_dataset(
    session: Session,
    project: Project,
    rows: Sequence[LabelRow],
    excluded_annotators: Iterable[uuid.UUID] = (),
) -> PreferenceData:
    """The labelled pairs (left/right/equal) as a validated ``PreferenceData``.

    ``excluded_annotators`` (whose rows the caller left out) is recorded in the metadata.
    """
    kept = [r for r in rows if r.annotation.choice is not None and _label(r) is not None]
    if not kept:
        raise InvalidInput("project_id", "no left/right/equal answers to export yet")
    arrays = trajectory_arrays(session, {s.trajectory_id for r in kept for s in (r.seg_a, r.seg_b)})
    dropped = {
        c.value: sum(r.annotation.choice is c for r in rows) for c in (Choice.SKIP, Choice.BOTH_BAD)
    }
    meta = {
        "source": "recouple-studio",
        "project_id": str(project.id),
        "annotation_ids": [str(r.annotation.id) for r in kept],
        "annotator_ids": [str(r.annotation.annotator_id) for r in kept],
        "dropped": dropped,
        "excluded_annotators": sorted(str(a) for a in excluded_annotators),
    }
    return labelled_dataset(project, [(r.annotation, r.seg_a, r.seg_b) for r in kept], arrays, meta)


def _label(row: LabelRow) -> float | None:
    choice = row.annotation.choice
    return None if choice is None else label_for(choice, row.annotation.presented_order)


def dataset_bytes(data: PreferenceData, export_dir: Path) -> bytes:
    """The dataset file's bytes (written through ``PreferenceData.save``, then removed)."""
    export_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=export_dir) as tmp:
        path = data.save(Path(tmp) / "labels.npz")
        return path.read_bytes()
