"""The relay's sweep: stale runs requeued or failed, label triggers, resending queued runs."""

from __future__ import annotations

import uuid
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.db.base import utcnow
from server.db.models import Annotation, Query, RenderStatus, Trajectory
from server.db.quality_models import RepeatCheck
from server.db.training_models import (
    ProjectTraining,
    TrainingRun,
    TrainingRunStatus,
    TrainingTrigger,
)
from tests.worker.factories import (
    TINY_CONFIG,
    add_labels,
    labelled_project,
    queue_run,
    seed_project,
)
from worker.jobs.claims import claim_run
from worker.jobs.snapshot import count_labels, take_snapshot
from worker.relay import (
    recover_stale,
    resend_pending_renders,
    resend_queued,
    sweep,
    trigger_label_runs,
)
from worker.settings import WorkerSettings


def _age_heartbeat(factory: sessionmaker[Session], seconds: float) -> None:
    with factory.begin() as session:
        session.execute(
            sa.update(TrainingRun).values(heartbeat_at=utcnow() - timedelta(seconds=seconds))
        )


def _runs(factory: sessionmaker[Session]) -> list[TrainingRun]:
    with factory() as session:
        return list(session.scalars(sa.select(TrainingRun).order_by(TrainingRun.created_at)))


def test_a_stale_run_is_requeued_then_failed_when_out_of_attempts(
    factory: sessionmaker[Session],
) -> None:
    run_id = queue_run(factory, labelled_project(factory, 5).project_id, max_attempts=2)
    assert claim_run(factory, run_id, "w1", 60.0) is not None
    assert recover_stale(factory, 60.0) == 0  # its heartbeat is fresh
    _age_heartbeat(factory, 120)
    assert recover_stale(factory, 60.0) == 1
    (run,) = _runs(factory)
    assert (
        run.status is TrainingRunStatus.QUEUED
        and run.claim_token is None
        and run.dispatched_at is None
    )
    assert claim_run(factory, run_id, "w2", 60.0) is not None  # attempt 2 of 2
    _age_heartbeat(factory, 120)
    recover_stale(factory, 60.0)
    (run,) = _runs(factory)
    assert run.status is TrainingRunStatus.FAILED and "no attempts left" in (run.error or "")


def test_label_triggers_fire_once_per_n_new_labels(factory: sessionmaker[Session]) -> None:
    seeded = labelled_project(factory, 7)
    with factory.begin() as session:
        session.add(
            ProjectTraining(
                project_id=seeded.project_id,
                train_every=5,
                auto_promote=True,
                default_config={"config": TINY_CONFIG, "encoder": "hashing:16"},
            )
        )
    assert trigger_label_runs(factory) == 1
    assert trigger_label_runs(factory) == 0  # 7 labels, the last run fired at 7
    with factory.begin() as session:
        add_labels(session, seeded, 4, seed=1)
    assert trigger_label_runs(factory) == 0  # 4 new labels < 5
    with factory.begin() as session:
        add_labels(session, seeded, 1, seed=2)
    assert trigger_label_runs(factory) == 1
    runs = _runs(factory)
    assert [r.trigger_label_count for r in runs] == [7, 12]
    assert all(r.trigger is TrainingTrigger.LABELS and r.encoder == "hashing:16" for r in runs)
    assert runs[0].config == TINY_CONFIG


def test_repeat_checks_count_toward_no_label_trigger(factory: sessionmaker[Session]) -> None:
    """Answers to repeat checks stay out of training, so they trigger no run either."""
    seeded = labelled_project(factory, 6)
    with factory.begin() as session:
        answers = list(
            session.scalars(
                sa.select(Annotation)
                .join(Query, Query.id == Annotation.query_id)
                .where(Query.project_id == seeded.project_id)
                .order_by(Annotation.id)
            )
        )
        for repeat, original in ((answers[0], answers[1]), (answers[2], answers[3])):
            session.add(RepeatCheck(query_id=repeat.query_id, original_id=original.id))
        session.add(
            ProjectTraining(
                project_id=seeded.project_id,
                train_every=5,
                auto_promote=True,
                default_config={"config": TINY_CONFIG, "encoder": "hashing:16"},
            )
        )
    with factory() as session:
        assert count_labels(session, seeded.project_id) == 4
        snapshot = take_snapshot(session, seeded.project_id, 0.0, fps=10)
        assert snapshot.record["count"] == 4
    assert trigger_label_runs(factory) == 0  # 6 answers, 4 of them labels: fewer than 5
    with factory.begin() as session:
        add_labels(session, seeded, 1, seed=1)
    assert trigger_label_runs(factory) == 1
    assert [r.trigger_label_count for r in _runs(factory)] == [5]


def test_queued_runs_are_resent_when_never_sent_or_not_started(
    factory: sessionmaker[Session],
) -> None:
    run_id = queue_run(factory, labelled_project(factory, 3).project_id)
    sent: list[tuple[str, dict[str, Any]]] = []

    def send(name: str, kwargs: dict[str, Any]) -> None:
        sent.append((name, kwargs))

    assert resend_queued(factory, send, 60.0) == 0  # sent at creation, a moment ago
    with factory.begin() as session:
        session.execute(sa.update(TrainingRun).values(dispatched_at=None))
    assert resend_queued(factory, send, 60.0) == 1
    assert sent == [("recouple.train_reward_model", {"run_id": str(run_id)})]
    assert resend_queued(factory, send, 60.0) == 0  # stamped: not again within 60 s
    claim_run(factory, run_id, "w", 60.0)
    with factory.begin() as session:
        session.execute(sa.update(TrainingRun).values(dispatched_at=utcnow() - timedelta(hours=1)))
    assert resend_queued(factory, send, 60.0) == 0  # running runs are never resent


def test_a_sweep_reports_each_step(
    factory: sessionmaker[Session], worker_settings: WorkerSettings
) -> None:
    queue_run(factory, labelled_project(factory, 3).project_id)
    with factory.begin() as session:
        session.execute(sa.update(TrainingRun).values(dispatched_at=None))
    report = sweep(factory, worker_settings, lambda name, kwargs: None)
    assert report == {"recovered": 0, "triggered": 0, "sent": 1, "renders": 0}


def _trajectory(factory: sessionmaker[Session], status: RenderStatus, age: float) -> str:
    with factory.begin() as session:
        project = seed_project(session).project_id
        traj = Trajectory(
            project_id=project,
            content_hash=uuid.uuid4().hex,
            source="test",
            length=8,
            arrays=b"",
            has_states=False,
            render_status=status,
            meta={},
            created_at=utcnow() - timedelta(seconds=age),
        )
        session.add(traj)
        session.flush()
        return str(traj.id)


def test_pending_renders_are_resent_once_per_redispatch_period(
    factory: sessionmaker[Session],
) -> None:
    old = _trajectory(factory, RenderStatus.PENDING, age=120)
    _trajectory(factory, RenderStatus.PENDING, age=1)  # its upload's send may still arrive
    _trajectory(factory, RenderStatus.READY, age=120)
    _trajectory(factory, RenderStatus.FAILED, age=120)
    sent: list[tuple[str, dict[str, Any]]] = []

    def send(name: str, kwargs: dict[str, Any]) -> None:
        sent.append((name, kwargs))

    assert resend_pending_renders(factory, send, 60.0) == 1
    assert sent == [("recouple.render_trajectory", {"trajectory_id": old})]
    assert resend_pending_renders(factory, send, 60.0) == 0  # stamped: not again within 60 s
    with factory.begin() as session:
        session.execute(
            sa.update(Trajectory).values(render_sent_at=utcnow() - timedelta(seconds=61))
        )
    assert resend_pending_renders(factory, send, 60.0) == 2  # both pending ones, once each
