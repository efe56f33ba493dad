"""Celery tasks: thin wrappers that parse ids and call the plain jobs.

Only transient infrastructure errors (the database or the broker unreachable) are retried,
with back-off; domain errors are recorded on the run (or the trajectory) by the job and the
task returns.
"""

from __future__ import annotations

import socket
import uuid
from typing import Any

import sqlalchemy as sa
from celery import Task, shared_task
from celery.exceptions import SoftTimeLimitExceeded
from kombu.exceptions import OperationalError as BrokerError

from server.jobs import RENDER_TRAJECTORY
from server.rendering import render_trajectory as render_job
from worker.celery_app import EVALUATE_MODEL, TRAIN_REWARD_MODEL
from worker.jobs.evaluation import evaluate_version
from worker.jobs.training import JobContext, run_training
from worker.resources import language_encoder, session_factory
from worker.settings import get_worker_settings

TRANSIENT = (sa.exc.OperationalError, sa.exc.InterfaceError, BrokerError, ConnectionError)
# The policy of the long jobs (training, rendering): acknowledged after they finish, requeued
# when the worker dies, retried with back-off only on TRANSIENT errors.
LONG_JOB: dict[str, Any] = {
    "bind": True,
    "acks_late": True,
    "reject_on_worker_lost": True,
    "autoretry_for": TRANSIENT,
    "retry_backoff": 5,
    "retry_backoff_max": 300,
    "max_retries": 8,
}


def worker_name(task: Task) -> str:
    """``host:task id`` of the running task, as recorded in claims."""
    return f"{task.request.hostname or socket.gethostname()}:{task.request.id}"


def job_context(worker: str) -> JobContext:
    """The job's context from the worker's settings."""
    settings = get_worker_settings()
    return JobContext(
        data_dir=settings.data_dir,
        load_encoder=language_encoder,
        worker=worker,
        heartbeat_seconds=settings.heartbeat_seconds,
        stale_after_seconds=settings.stale_after_seconds,
        fatal_errors=(SoftTimeLimitExceeded,),
    )


@shared_task(name=TRAIN_REWARD_MODEL, **LONG_JOB)
def train_reward_model(self: Task, run_id: str) -> str:
    """Train, evaluate and register the model of one training run (idempotent)."""
    return run_training(session_factory(), uuid.UUID(run_id), job_context(worker_name(self))).value


@shared_task(
    name=EVALUATE_MODEL,
    bind=True,
    acks_late=True,
    autoretry_for=TRANSIENT,
    retry_backoff=5,
    max_retries=8,
)
def evaluate_model(self: Task, version_id: str) -> dict[str, Any]:
    """Re-measure a registered version on the project's held-out labels (safe to repeat)."""
    return evaluate_version(
        session_factory(), uuid.UUID(version_id), job_context(worker_name(self))
    )


@shared_task(name=RENDER_TRAJECTORY, **LONG_JOB)
def render_trajectory(self: Task, trajectory_id: str) -> str:
    """Encode one trajectory's video; a no-op when it is already rendered (safe to repeat).

    The time limit is ``RECOUPLE_RENDER_SOFT_TIME_LIMIT`` (``task_annotations``); running past
    it fails the render, recorded on the trajectory, without a retry.
    """
    return render_job(session_factory(), get_worker_settings(), trajectory_id).value
