"""Stored answers to a ``recouple_core`` preference dataset: the one translation.

The label export (:mod:`server.export.service`) and the worker's training snapshot
(``worker.jobs.snapshot``) both build their datasets here, so an exported file holds exactly
the pairs and labels a training run of the same answers sees. FastAPI-free (an import-linter
contract): the worker imports it.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from recouple_core.dataset import PreferenceData
from server.db.models import Annotation, Choice, PresentedOrder, Project, Segment
from server.trajectories.blobs import unpack
from server.trajectories.repository import arrays_of

LabelledPair = tuple[Annotation, Segment, Segment]
"""An answer with the segments it compared: (annotation, segment A, segment B)."""


def label_for(choice: Choice, order: PresentedOrder) -> float | None:
    """The dataset label (1: A preferred, 0: B, 0.5: equal) or None for skip / both bad.

    The screen's left side is segment A when the pair was presented in order AB.
    """
    if choice is Choice.EQUAL:
        return 0.5
    if choice not in (Choice.LEFT, Choice.RIGHT):
        return None
    left_is_a = order is PresentedOrder.AB
    return 1.0 if (choice is Choice.LEFT) == left_is_a else 0.0


def trajectory_arrays(
    session: Session, ids: Iterable[uuid.UUID]
) -> dict[uuid.UUID, dict[str, np.ndarray]]:
    """The stored arrays (``obs``, ``actions``, maybe ``states``) of these trajectories."""
    return {traj_id: unpack(blob) for traj_id, blob in arrays_of(session, set(ids)).items()}


def labelled_dataset(
    project: Project,
    pairs: Sequence[LabelledPair],
    arrays: Mapping[uuid.UUID, Mapping[str, np.ndarray]],
    meta: Mapping[str, Any],
) -> PreferenceData:
    """The project's labelled pairs (left, right or equal answers) as ``PreferenceData``.

    Args:
        project: The pairs' project: its task text is the dataset's only task.
        pairs: Answers whose choice is left, right or equal, with their segments.
        arrays: :func:`trajectory_arrays` of every segment's trajectory.
        meta: The dataset's provenance (stored with it).

    Raises:
        ValueError: If a pair's answer is a skip or "both bad" (no label), or there are no pairs.
    """
    if not pairs:
        raise ValueError("no labelled pairs")
    labels = [label_for(_choice(a), a.presented_order) for a, _, _ in pairs]
    if any(label is None for label in labels):
        raise ValueError("skips and 'both bad' answers have no label")

    def cut(segment: Segment, key: str) -> np.ndarray:
        return arrays[segment.trajectory_id][key][segment.start : segment.end]

    return PreferenceData(
        obs_a=np.stack([cut(a, "obs") for _, a, _ in pairs]),
        act_a=np.stack([cut(a, "actions") for _, a, _ in pairs]),
        obs_b=np.stack([cut(b, "obs") for _, _, b in pairs]),
        act_b=np.stack([cut(b, "actions") for _, _, b in pairs]),
        label=np.array(labels, dtype=np.float32),
        task_id=np.zeros(len(pairs), dtype=np.int64),
        task_texts=(project.task_text,),
        task_names=(project.name,),
        rationale=np.array([a.rationale for a, _, _ in pairs], dtype=str),
        meta=dict(meta),
    )


def _choice(annotation: Annotation) -> Choice:
    if annotation.choice is None:
        raise ValueError(f"annotation {annotation.id} has no answer yet")
    return annotation.choice
