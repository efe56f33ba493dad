"""The relay: a thread in every worker that makes the database the source of truth.

Each sweep (every ``relay_seconds``):

1. a run ``running`` without a heartbeat for ``stale_after_seconds`` (its worker was killed)
   goes back to ``queued`` while it has attempts left, else it is marked ``failed``;
2. a project with ``train_every = N`` gets a label-triggered run once N labels have arrived
   since the last one (a unique constraint makes concurrent relays create it once);
3. a ``queued`` run not (re)sent for ``redispatch_seconds`` is sent to the broker again;
4. so is the render of a trajectory still ``pending`` that long after its upload or last resend.

So a training request or an upload survives a broker outage (the API commits the row, its send
fails, a later sweep sends it) and a SIGKILLed worker (the run is requeued, the task is
idempotent; a render's message is redelivered or, failing that, re-sent).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.orm import Session, sessionmaker

from server.db.base import utcnow
from server.db.training_models import (
    ProjectTraining,
    TrainingRun,
    TrainingRunStatus,
    TrainingTrigger,
    new_run,
)
from server.jobs import RENDER_TRAJECTORY
from server.trajectories.repository import mark_render_sent, pending_unsent_ids
from worker.celery_app import TRAIN_REWARD_MODEL
from worker.jobs.snapshot import count_labels
from worker.settings import WorkerSettings

log = logging.getLogger(__name__)

Send = Callable[[str, dict[str, Any]], None]


def recover_stale(factory: sessionmaker[Session], stale_after: float) -> int:
    """Requeue (or fail, when out of attempts) runs whose worker stopped beating."""
    cutoff = utcnow() - timedelta(seconds=stale_after)
    stale = sa.and_(
        TrainingRun.status == TrainingRunStatus.RUNNING, TrainingRun.heartbeat_at < cutoff
    )
    with factory.begin() as session:
        failed = session.execute(
            sa.update(TrainingRun)
            .where(stale, TrainingRun.attempts >= TrainingRun.max_attempts)
            .values(
                status=TrainingRunStatus.FAILED,
                claim_token=None,
                finished_at=utcnow(),
                error="worker lost (no heartbeat) and no attempts left",
            )
        ).rowcount  # type: ignore[attr-defined]
        requeued = session.execute(
            sa.update(TrainingRun)
            .where(stale)
            .values(
                status=TrainingRunStatus.QUEUED,
                claim_token=None,
                dispatched_at=None,
                error="worker lost (no heartbeat); requeued",
            )
        ).rowcount  # type: ignore[attr-defined]
    return int(failed) + int(requeued)


def trigger_label_runs(factory: sessionmaker[Session]) -> int:
    """Create the label-triggered runs that are due; returns how many were created."""
    created = 0
    with factory() as session:
        settings = session.scalars(
            sa.select(ProjectTraining).where(ProjectTraining.train_every.is_not(None))
        ).all()
        due = [(s.project_id, s.train_every, dict(s.default_config)) for s in settings]
    for project_id, every, request in due:
        assert every is not None
        with factory.begin() as session:
            labels = count_labels(session, project_id)
            last = session.scalar(
                sa.select(sa.func.max(TrainingRun.trigger_label_count)).where(
                    TrainingRun.project_id == project_id
                )
            )
            if labels - (last or 0) < every:
                continue
            try:
                with session.begin_nested():
                    session.add(
                        new_run(
                            project_id, TrainingTrigger.LABELS, request, trigger_label_count=labels
                        )
                    )
                created += 1
            except sa.exc.IntegrityError:
                log.info(
                    "project %s: another relay created the run at %d labels", project_id, labels
                )
    return created


def resend_queued(factory: sessionmaker[Session], send: Send, redispatch_after: float) -> int:
    """Send runs that are queued but were never sent, or not started for a while."""
    cutoff = utcnow() - timedelta(seconds=redispatch_after)
    due = sa.or_(TrainingRun.dispatched_at.is_(None), TrainingRun.dispatched_at < cutoff)
    with factory() as session:
        ids = session.scalars(
            sa.select(TrainingRun.id)
            .where(TrainingRun.status == TrainingRunStatus.QUEUED, due)
            .order_by(TrainingRun.created_at)
        ).all()
    for run_id in ids:
        send(TRAIN_REWARD_MODEL, {"run_id": str(run_id)})
        with factory.begin() as session:
            session.execute(
                sa.update(TrainingRun)
                .where(TrainingRun.id == run_id)
                .values(dispatched_at=utcnow())
            )
    return len(ids)


def resend_pending_renders(
    factory: sessionmaker[Session], send: Send, redispatch_after: float
) -> int:
    """Send the renders still pending ``redispatch_after`` seconds after their last send."""
    with factory() as session:
        ids = pending_unsent_ids(session, utcnow() - timedelta(seconds=redispatch_after))
    for traj_id in ids:
        send(RENDER_TRAJECTORY, {"trajectory_id": str(traj_id)})
        with factory.begin() as session:
            mark_render_sent(session, traj_id, utcnow())
    return len(ids)


def sweep(factory: sessionmaker[Session], settings: WorkerSettings, send: Send) -> dict[str, int]:
    """One pass of the four steps above."""
    recovered = recover_stale(factory, settings.stale_after_seconds)
    triggered = trigger_label_runs(factory)
    sent = resend_queued(factory, send, settings.redispatch_seconds)
    renders = resend_pending_renders(factory, send, settings.redispatch_seconds)
    return {"recovered": recovered, "triggered": triggered, "sent": sent, "renders": renders}


class Relay:
    """Runs :func:`sweep` on a daemon thread until stopped; errors are logged and retried."""

    def __init__(
        self, factory: sessionmaker[Session], settings: WorkerSettings, send: Send
    ) -> None:
        self._args = (factory, settings, send)
        self._period = settings.relay_seconds
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="recouple-relay", daemon=True)

    def start(self) -> None:
        """Start sweeping."""
        self._thread.start()

    def stop(self) -> None:
        """Stop after the current sweep."""
        self._stop.set()
        self._thread.join(timeout=self._period + 30)

    def _loop(self) -> None:
        while True:
            try:
                report = sweep(*self._args)
                if any(report.values()):
                    log.info("relay: %s", report)
            except (sa.exc.SQLAlchemyError, BrokerError, ConnectionError, OSError):
                log.warning("relay sweep failed; retrying", exc_info=True)
            if self._stop.wait(self._period):
                return
