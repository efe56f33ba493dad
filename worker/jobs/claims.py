"""Compare-and-set transitions of a training run, each in its own short transaction.

A worker owns a run only while the run's ``claim_token`` is the one it wrote: every later
write (progress, heartbeat, success, failure) is conditional on that token, so a worker that
lost its claim (declared dead, then woke up) can change nothing.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.db.base import utcnow
from server.db.training_models import TrainingRun, TrainingRunStatus

log = logging.getLogger(__name__)


class ClaimLost(RuntimeError):
    """Another worker took the run over; this attempt must stop without writing."""


@dataclass(frozen=True)
class Claim:
    """This worker's hold on one attempt of a run."""

    run_id: uuid.UUID
    token: str
    attempt: int


def _owned(claim: Claim) -> sa.ColumnElement[bool]:
    return sa.and_(
        TrainingRun.id == claim.run_id,
        TrainingRun.claim_token == claim.token,
        TrainingRun.status == TrainingRunStatus.RUNNING,
    )


def claim_run(
    factory: sessionmaker[Session], run_id: uuid.UUID, worker: str, stale_after: float
) -> Claim | None:
    """Take the run if it is queued, or running without a heartbeat for ``stale_after`` s.

    Returns None (and changes nothing) when the run is finished, out of attempts, or held by
    a live worker: a redelivered or duplicated message is then a no-op.
    """
    now = utcnow()
    token = uuid.uuid4().hex
    claimable = sa.or_(
        TrainingRun.status == TrainingRunStatus.QUEUED,
        sa.and_(
            TrainingRun.status == TrainingRunStatus.RUNNING,
            TrainingRun.heartbeat_at < now - timedelta(seconds=stale_after),
        ),
    )
    stmt = (
        sa.update(TrainingRun)
        .where(TrainingRun.id == run_id, claimable, TrainingRun.attempts < TrainingRun.max_attempts)
        .values(
            status=TrainingRunStatus.RUNNING,
            claim_token=token,
            worker=worker,
            attempts=TrainingRun.attempts + 1,
            started_at=now,
            heartbeat_at=now,
            error=None,
        )
        .returning(TrainingRun.attempts)
    )
    with factory.begin() as session:
        attempt = session.execute(stmt).scalar_one_or_none()
    return None if attempt is None else Claim(run_id, token, attempt)


def update_progress(factory: sessionmaker[Session], claim: Claim, progress: dict[str, Any]) -> None:
    """Record progress and a heartbeat; raises :class:`ClaimLost` if the run is not ours."""
    _write(factory, claim, progress=progress, heartbeat_at=utcnow())


def mark_failed(factory: sessionmaker[Session], claim: Claim, error: str) -> bool:
    """Record a domain error; the run is not retried. False if the claim was lost."""
    try:
        _write(factory, claim, status=TrainingRunStatus.FAILED, error=error, finished_at=utcnow())
    except ClaimLost:
        return False
    return True


def release(factory: sessionmaker[Session], claim: Claim, error: str) -> None:
    """Give the run back to the queue after a transient error (a retry will claim it)."""
    values = {"status": TrainingRunStatus.QUEUED, "claim_token": None, "error": error}
    _write(factory, claim, **values)


def _write(factory: sessionmaker[Session], claim: Claim, **values: Any) -> None:
    with factory.begin() as session:
        result = session.execute(sa.update(TrainingRun).where(_owned(claim)).values(**values))
    if result.rowcount != 1:  # type: ignore[attr-defined]
        raise ClaimLost(f"run {claim.run_id}: claim {claim.token[:8]} is no longer held")


def assert_owned(session: Session, claim: Claim) -> TrainingRun:
    """The run, locked for this transaction; raises :class:`ClaimLost` if it is not ours."""
    run = session.scalars(sa.select(TrainingRun).where(_owned(claim)).with_for_update()).first()
    if run is None:
        raise ClaimLost(f"run {claim.run_id}: claim {claim.token[:8]} is no longer held")
    return run


@contextmanager
def heartbeat(factory: sessionmaker[Session], claim: Claim, every: float) -> Iterator[None]:
    """Keep ``heartbeat_at`` fresh from a thread while the body runs (long silent phases)."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(every):
            try:
                _write(factory, claim, heartbeat_at=utcnow())
            except ClaimLost:
                return
            except sa.exc.OperationalError:
                log.warning("heartbeat of run %s failed; retrying", claim.run_id, exc_info=True)

    thread = threading.Thread(target=beat, name=f"heartbeat-{claim.run_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
