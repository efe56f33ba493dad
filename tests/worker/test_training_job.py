"""run_training on the real test database: snapshot, train, checkpoint, register, promote."""

from __future__ import annotations

import numpy as np
import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from recouple_core.checkpoint import load_checkpoint
from server.db.training_models import (
    ModelPromotion,
    ModelVersion,
    TrainingRun,
    TrainingRunStatus,
    active_version,
)
from tests.worker.factories import labelled_project, queue_run, seed_project
from worker.jobs.claims import ClaimLost, claim_run, update_progress
from worker.jobs.snapshot import is_held_out, pair_key
from worker.jobs.training import JobContext, Outcome, run_training


def _versions(factory: sessionmaker[Session]) -> list[ModelVersion]:
    with factory() as session:
        return list(session.scalars(sa.select(ModelVersion).order_by(ModelVersion.version)))


def _run(factory: sessionmaker[Session], run_id: object) -> TrainingRun:
    with factory() as session:
        return session.get_one(TrainingRun, run_id)


def test_run_trains_registers_and_promotes_the_first_model(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 60)
    run_id = queue_run(factory, seeded.project_id)
    assert run_training(factory, run_id, ctx) is Outcome.SUCCEEDED
    run = _run(factory, run_id)
    assert run.status is TrainingRunStatus.SUCCEEDED and run.attempts == 1
    assert run.progress["update"] == 40 and run.progress["done"] is True
    snap = run.label_snapshot
    assert snap is not None and snap["count"] == 60 == snap["n_train"] + snap["n_holdout"]
    assert set(snap["holdout_ids"]) <= set(snap["annotation_ids"]) and snap["n_holdout"] > 0
    (version,) = _versions(factory)
    assert version.version == 1 and version.run_id == run_id
    assert version.method == "recouple-ec"  # the labels carry rationales
    assert version.label_snapshot["hash"] == snap["hash"]
    assert version.holdout_accuracy is not None and version.holdout_accuracy > 0.6
    ckpt = load_checkpoint(ctx.data_dir / version.checkpoint)
    assert ckpt.config["train"]["max_updates"] == 40 and ckpt.encoder_spec == "hashing:16"
    with factory() as session:
        active = session.scalars(active_version(seeded.project_id)).first()
    assert active is not None and active.id == version.id


def test_held_out_split_is_stable_and_about_the_requested_share() -> None:
    keys = [
        pair_key((f"h{i % 50}", i, i + 8), (f"h{i % 7}", 2 * i, 2 * i + 8)) for i in range(2000)
    ]
    share = np.mean([is_held_out(k, 0.2) for k in keys])
    assert 0.17 < share < 0.23
    assert [is_held_out(k, 0.2) for k in keys] == [is_held_out(k, 0.2) for k in keys]
    assert pair_key(("x", 0, 8), ("y", 4, 12)) == pair_key(("y", 4, 12), ("x", 0, 8))
    assert pair_key(("x", 0, 8), ("y", 4, 12)) != pair_key(("x", 0, 8), ("y", 5, 13))


def test_a_redelivered_run_is_a_no_op(factory: sessionmaker[Session], ctx: JobContext) -> None:
    seeded = labelled_project(factory, 30)
    run_id = queue_run(factory, seeded.project_id)
    assert run_training(factory, run_id, ctx) is Outcome.SUCCEEDED
    assert run_training(factory, run_id, ctx) is Outcome.SKIPPED
    assert len(_versions(factory)) == 1 and _run(factory, run_id).attempts == 1


def test_without_rationales_the_default_method_is_bt_multi(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 30, rationale="")
    run_training(factory, queue_run(factory, seeded.project_id), ctx)
    assert [v.method for v in _versions(factory)] == ["bt-multi"]


def test_a_project_without_labels_fails_and_registers_nothing(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    with factory.begin() as session:
        seeded = seed_project(session)
    run_id = queue_run(factory, seeded.project_id)
    assert run_training(factory, run_id, ctx) is Outcome.FAILED
    run = _run(factory, run_id)
    assert run.status is TrainingRunStatus.FAILED and "none left to train on" in (run.error or "")
    assert _versions(factory) == []
    assert run_training(factory, run_id, ctx) is Outcome.SKIPPED  # failed runs stay failed


def test_a_bad_config_is_a_domain_error(factory: sessionmaker[Session], ctx: JobContext) -> None:
    seeded = labelled_project(factory, 20)
    run_id = queue_run(factory, seeded.project_id, config={"max_updates": 0})
    assert run_training(factory, run_id, ctx) is Outcome.FAILED
    assert "max_updates must be at least 1" in (_run(factory, run_id).error or "")


def test_an_equal_model_is_registered_but_not_promoted(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 40)
    first = queue_run(factory, seeded.project_id)
    second = queue_run(factory, seeded.project_id)
    run_training(factory, first, ctx)
    run_training(factory, second, ctx)  # same labels, same seed: the same accuracy
    v1, v2 = _versions(factory)
    assert v2.holdout_accuracy == v1.holdout_accuracy
    assert v2.metrics["active_before"] == {"version": 1, "accuracy": v1.holdout_accuracy}
    with factory() as session:
        assert session.scalars(active_version(seeded.project_id)).one().id == v1.id
        assert session.scalar(sa.select(sa.func.count()).select_from(ModelPromotion)) == 1


def test_a_claim_is_exclusive_until_its_heartbeat_goes_stale(
    factory: sessionmaker[Session],
) -> None:
    seeded = labelled_project(factory, 10)
    run_id = queue_run(factory, seeded.project_id)
    first = claim_run(factory, run_id, "w1", stale_after=30.0)
    assert first is not None and first.attempt == 1
    assert claim_run(factory, run_id, "w2", stale_after=30.0) is None
    second = claim_run(factory, run_id, "w2", stale_after=0.0)  # w1's heartbeat counts as stale
    assert second is not None and second.attempt == 2
    with pytest.raises(ClaimLost):  # the superseded worker can no longer write
        update_progress(factory, first, {"update": 1})
    update_progress(factory, second, {"update": 1})
    assert _run(factory, run_id).worker == "w2"


def test_a_superseded_attempt_registers_nothing(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 20)
    run_id = queue_run(factory, seeded.project_id, max_attempts=1)
    assert claim_run(factory, run_id, "other", stale_after=30.0) is not None
    assert run_training(factory, run_id, ctx) is Outcome.SKIPPED  # held by a live worker
    assert _versions(factory) == [] and _run(factory, run_id).worker == "other"


def test_a_version_is_re_evaluated_on_the_held_out_labels_of_now(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    from tests.worker.factories import add_labels
    from worker.jobs.evaluation import evaluate_version

    seeded = labelled_project(factory, 30)
    run_training(factory, queue_run(factory, seeded.project_id), ctx)
    (version,) = _versions(factory)
    with factory.begin() as session:
        add_labels(session, seeded, 30, seed=1)
    record = evaluate_version(factory, version.id, ctx)
    assert record["n_holdout"] > version.label_snapshot["n_holdout"]
    assert record["accuracy"] is not None and 0.0 <= record["accuracy"] <= 1.0
    (version,) = _versions(factory)
    assert version.metrics["evaluations"] == [record]
