"""``run_training``: the plain, idempotent job behind ``recouple.train_reward_model``.

Claim the run (a no-op when it is finished or held by a live worker), snapshot the project's
labels, train with ``recouple_core`` (seeded; method and hyper-parameters from the run's JSON
config), compare with the active model on the same held-out labels, write the checkpoint
atomically under ``models/<project>/<run>/``, then register the version and mark the run
succeeded in one transaction. Domain errors are recorded on the run and not retried;
infrastructure errors give the run back to the queue and propagate (the task retries).
"""

from __future__ import annotations

import enum
import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from recouple_core.checkpoint import load_checkpoint, save_checkpoint
from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.reward.model import RewardModel
from recouple_core.training.data import PairTensors
from recouple_core.training.ensemble import fit_ensemble
from recouple_core.training.evaluation import accuracy_by_task, mean_accuracy
from recouple_core.training.fit import fit
from server.db.training_models import TrainingRun
from worker.jobs.claims import (
    Claim,
    ClaimLost,
    claim_run,
    heartbeat,
    mark_failed,
    release,
    update_progress,
)
from worker.jobs.refill import refill_after
from worker.jobs.registry import TrainedModel, current_version, register
from worker.jobs.snapshot import LabelSnapshot, take_snapshot

log = logging.getLogger(__name__)

ENSEMBLE_SIZE = "ensemble_size"  # the run config's key (server.training.service stores it)

EncoderLoader = Callable[[str], LanguageEncoder]


class Outcome(enum.StrEnum):
    """What one call of :func:`run_training` did."""

    SUCCEEDED = "succeeded"
    FAILED = "failed"
    SKIPPED = "skipped"  # finished already, out of attempts, or held by another worker
    LOST = "lost"  # another worker took the run over mid-way


@dataclass(frozen=True)
class JobContext:
    """Where checkpoints go and how the run is kept alive."""

    data_dir: Path
    load_encoder: EncoderLoader
    worker: str = "worker"
    heartbeat_seconds: float = 5.0
    stale_after_seconds: float = 60.0
    # Further exceptions that end the attempt as failed (the task adds its time limit).
    fatal_errors: tuple[type[BaseException], ...] = ()


def resolve_config(requested: dict[str, Any], data: PreferenceData) -> TrainConfig:
    """The run's TrainConfig; without a method, ReCouPLe-EC if labels carry rationales."""
    config = {k: v for k, v in requested.items() if k != ENSEMBLE_SIZE}
    if config.get("method") in (None, "auto"):
        config["method"] = "recouple-ec" if bool(data.has_rationale.any()) else "bt-multi"
    return TrainConfig.from_dict(config)


def run_training(factory: sessionmaker[Session], run_id: uuid.UUID, ctx: JobContext) -> Outcome:
    """Train, evaluate and register the model of run ``run_id`` (see the module docstring)."""
    claim = claim_run(factory, run_id, ctx.worker, ctx.stale_after_seconds)
    if claim is None:
        return Outcome.SKIPPED
    domain_errors: tuple[type[BaseException], ...] = (ValueError, TypeError, RuntimeError)
    domain_errors += ctx.fatal_errors
    try:
        with heartbeat(factory, claim, ctx.heartbeat_seconds):
            _train_and_register(factory, claim, ctx)
    except ClaimLost:
        log.warning("run %s was taken over; this attempt stops", run_id)
        return Outcome.LOST
    except domain_errors as exc:
        # Bad data or config, a shape mismatch, out of memory: retrying cannot help.
        log.info("run %s failed: %s", run_id, exc)
        return (
            Outcome.FAILED
            if mark_failed(factory, claim, f"{type(exc).__name__}: {exc}")
            else Outcome.LOST
        )
    except sa.exc.SQLAlchemyError as exc:
        _try_release(factory, claim, exc)
        raise
    return Outcome.SUCCEEDED


def _try_release(factory: sessionmaker[Session], claim: Claim, exc: Exception) -> None:
    try:
        release(factory, claim, f"transient: {type(exc).__name__}")
    except (ClaimLost, sa.exc.SQLAlchemyError):
        log.warning("could not release run %s; it goes stale and is reclaimed", claim.run_id)


@dataclass(frozen=True)
class _RunInputs:
    project_id: uuid.UUID
    requested: dict[str, Any]
    encoder: str
    snapshot: LabelSnapshot
    active: tuple[int, str, str] | None  # (version, checkpoint, encoder) of the active model


def _read_inputs(factory: sessionmaker[Session], claim: Claim) -> _RunInputs:
    with factory() as session:
        run = session.get_one(TrainingRun, claim.run_id)
        snapshot = take_snapshot(session, run.project_id, run.holdout_fraction)
        active = current_version(session, run.project_id)
        ref = None if active is None else (active.version, active.checkpoint, active.encoder)
        return _RunInputs(run.project_id, dict(run.config), run.encoder, snapshot, ref)


def _train_and_register(factory: sessionmaker[Session], claim: Claim, ctx: JobContext) -> None:
    inputs = _read_inputs(factory, claim)
    snapshot = inputs.snapshot
    config = resolve_config(inputs.requested, snapshot.train)
    encoder = ctx.load_encoder(inputs.encoder)
    total = config.max_updates

    def on_progress(update: int, entry: dict[str, Any]) -> None:
        progress = {"update": update, "max_updates": total, "loss": entry["loss"]}
        update_progress(factory, claim, {**progress, "holdout_accuracy": entry.get("acc")})

    labels = snapshot.record["count"]
    update_progress(factory, claim, {"update": 0, "max_updates": total, "labels": labels})
    val = {"holdout": snapshot.holdout} if snapshot.holdout is not None else {}
    result = fit(snapshot.train, val, config, encoder, progress=False, callback=on_progress)
    (trained,) = result.models.values()
    accuracy = _accuracy(trained.model, snapshot.holdout, encoder)
    rival = _rival_accuracy(inputs.active, snapshot.holdout, ctx)
    relative = Path("models") / str(inputs.project_id) / str(claim.run_id)
    extra = _checkpoint_extra(config, snapshot, trained.metrics(), accuracy, rival)
    spec, dim = encoder.spec, encoder.dim
    save_checkpoint(
        ctx.data_dir / relative, trained.model, encoder_spec=spec, encoder_dim=dim, extra=extra
    )
    size = int(inputs.requested.get(ENSEMBLE_SIZE, 1))
    if size > 1:
        update_progress(factory, claim, {"update": total, "max_updates": total, "ensemble": size})
        members = fit_ensemble(snapshot.train, val, config, encoder, size)
        paths = _save_members(ctx.data_dir, relative, members, spec, dim, extra)
        extra["metrics"]["ensemble"] = {"size": size, "checkpoints": paths}
    model = TrainedModel(
        checkpoint=relative.as_posix(),
        encoder=spec,
        method=config.method,
        holdout_accuracy=accuracy,
        metrics=extra["metrics"],
        config=config.to_dict(),
        label_snapshot=snapshot.record,
        beats_active=_beats(accuracy, rival),
    )
    register(
        factory,
        claim,
        inputs.project_id,
        model,
        refill_after(claim.run_id, ctx.data_dir, ctx.load_encoder),
    )


def _save_members(
    data_dir: Path,
    relative: Path,
    members: list[RewardModel],
    spec: str,
    dim: int,
    extra: dict[str, Any],
) -> list[str]:
    """Write each member beside the version's checkpoint (``<run>-members/<k>``)."""
    paths = []
    for k, member in enumerate(members):
        path = relative.parent / f"{relative.name}-members" / str(k)
        member_extra = {**extra, "ensemble_member": k}
        save_checkpoint(
            data_dir / path, member, encoder_spec=spec, encoder_dim=dim, extra=member_extra
        )
        paths.append(path.as_posix())
    return paths


def _accuracy(
    model: RewardModel, holdout: PreferenceData | None, encoder: LanguageEncoder
) -> float | None:
    if holdout is None:
        return None
    per_task = accuracy_by_task(model, PairTensors(holdout, encoder))
    return mean_accuracy(per_task) if per_task else None  # only ties held out


def _rival_accuracy(
    active: tuple[int, str, str] | None, holdout: PreferenceData | None, ctx: JobContext
) -> dict[str, Any] | None:
    """The active model's accuracy on this run's held-out labels."""
    if active is None:
        return None
    version, checkpoint, spec = active
    ckpt = load_checkpoint(ctx.data_dir / checkpoint)
    return {"version": version, "accuracy": _accuracy(ckpt.model, holdout, ctx.load_encoder(spec))}


def _beats(accuracy: float | None, rival: dict[str, Any] | None) -> bool:
    if rival is None:
        return True  # the first model of a project becomes active
    if accuracy is None or rival["accuracy"] is None:
        return False  # nothing held out to compare on: promote by hand
    return bool(accuracy > rival["accuracy"])


def _checkpoint_extra(
    config: TrainConfig,
    snapshot: LabelSnapshot,
    train_metrics: dict[str, Any],
    accuracy: float | None,
    rival: dict[str, Any] | None,
) -> dict[str, Any]:
    data = snapshot.train
    summary = {
        k: v for k, v in snapshot.record.items() if k not in ("annotation_ids", "holdout_ids")
    }
    return {
        "method": config.method,
        "train": config.to_dict(),
        "task_texts": list(data.task_texts),
        "task_names": list(data.task_names),
        "data": {"n_pairs": data.n_pairs, "segment_length": data.segment_length, **summary},
        "metrics": {**train_metrics, "holdout_accuracy": accuracy, "active_before": rival},
    }
