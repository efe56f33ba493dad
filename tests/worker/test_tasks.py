"""Task policy: names, late acks, retries only for transient errors, failures recorded."""

from __future__ import annotations

import uuid
from pathlib import Path
from unittest import mock

import pytest
import sqlalchemy as sa
from celery.exceptions import SoftTimeLimitExceeded

from worker import tasks
from worker.celery_app import app
from worker.jobs.training import JobContext, Outcome
from worker.settings import WorkerSettings, get_worker_settings


def test_the_task_is_explicitly_named_late_acked_and_retries_only_transient_errors() -> None:
    task = app.tasks["recouple.train_reward_model"]
    assert task.acks_late is True and task.reject_on_worker_lost is True
    assert app.conf.worker_prefetch_multiplier == 1 and app.conf.task_soft_time_limit > 0
    retried = set(task.autoretry_for)
    assert sa.exc.OperationalError in retried
    assert not any(issubclass(ValueError, e) or issubclass(RuntimeError, e) for e in retried)


def test_the_render_task_is_late_acked_time_limited_and_retries_only_transient_errors() -> None:
    task = app.tasks["recouple.render_trajectory"]
    assert task.acks_late is True and task.reject_on_worker_lost is True
    limit = get_worker_settings().render_soft_time_limit
    assert (task.soft_time_limit, task.time_limit) == (limit, limit + 30)
    assert task.soft_time_limit < app.conf.task_soft_time_limit  # not the training limit
    retried = set(task.autoretry_for)
    assert sa.exc.OperationalError in retried and SoftTimeLimitExceeded not in retried
    assert not any(issubclass(ValueError, e) or issubclass(RuntimeError, e) for e in retried)


def test_the_task_calls_the_job_with_the_parsed_id() -> None:
    run_id = uuid.uuid4()
    with (
        mock.patch.object(tasks, "run_training", return_value=Outcome.SKIPPED) as job,
        mock.patch.object(tasks, "session_factory") as factory,
    ):
        assert tasks.train_reward_model.apply(kwargs={"run_id": str(run_id)}).get() == "skipped"
    args = job.call_args.args
    assert args[0] is factory.return_value and args[1] == run_id
    assert isinstance(args[2], JobContext) and SoftTimeLimitExceeded in args[2].fatal_errors


def test_a_transient_database_error_is_retried() -> None:
    error = sa.exc.OperationalError("SELECT 1", {}, Exception("connection refused"))
    with (
        mock.patch.object(tasks, "run_training", side_effect=error),
        mock.patch.object(tasks, "session_factory"),
        mock.patch.object(
            tasks.train_reward_model, "retry", side_effect=RuntimeError("retry")
        ) as retry,
        pytest.raises(RuntimeError, match="retry"),
    ):
        tasks.train_reward_model.apply(kwargs={"run_id": str(uuid.uuid4())}, throw=True).get()
    assert retry.called


def test_a_forked_pool_process_gets_its_own_engine(tmp_path: Path) -> None:
    from worker import resources

    settings = WorkerSettings(data_dir=tmp_path)
    with mock.patch.object(resources, "get_worker_settings", return_value=settings):
        resources.session_factory.cache_clear()
        parent = resources.session_factory()
        resources.reset_after_fork()
        child = resources.session_factory()
        resources.session_factory.cache_clear()
    assert child is not parent and child.kw["bind"] is not parent.kw["bind"]
