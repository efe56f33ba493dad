"""``evaluate_version``: a registered model's accuracy on the project's held-out labels now.

Labels keep arriving after a model is trained; this re-measures a version on every label of
the project's held-out share (the same stable split training uses, so none of them was
trained on) and appends the result to the version's metrics.
"""

from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from recouple_core.checkpoint import load_checkpoint
from recouple_core.training.data import PairTensors
from recouple_core.training.evaluation import accuracy_by_task, mean_accuracy
from server.db.base import utcnow
from server.db.training_models import ModelVersion
from worker.jobs.snapshot import take_snapshot
from worker.jobs.training import JobContext


def evaluate_version(
    factory: sessionmaker[Session], version_id: uuid.UUID, ctx: JobContext
) -> dict[str, Any]:
    """Measure the version and record ``{at, n_holdout, label_hash, accuracy}`` on it."""
    with factory() as session:
        version = session.get(ModelVersion, version_id)
        if version is None:
            raise ValueError(f"version_id: no model version {version_id}")
        fraction = float(version.label_snapshot.get("holdout_fraction", 0.2))
        snapshot = take_snapshot(session, version.project_id, fraction)
        checkpoint, spec = version.checkpoint, version.encoder
    ckpt = load_checkpoint(ctx.data_dir / checkpoint)
    accuracy = None
    if snapshot.holdout is not None:
        per_task = accuracy_by_task(
            ckpt.model, PairTensors(snapshot.holdout, ctx.load_encoder(spec))
        )
        accuracy = mean_accuracy(per_task) if per_task else None
    record = {
        "at": utcnow().isoformat(),
        "n_holdout": snapshot.record["n_holdout"],
        "label_hash": snapshot.record["hash"],
        "accuracy": accuracy,
    }
    with factory.begin() as session:
        row = session.get_one(ModelVersion, version_id, with_for_update=True)
        row.metrics = {**row.metrics, "evaluations": [*row.metrics.get("evaluations", []), record]}
    return record
