"""Background jobs, enqueued by name and sent only after the request's transaction commits.

The server never imports the worker: it names a job (``recouple.render_trajectory``) and hands
it to a :class:`JobDispatcher`. :class:`ThreadDispatcher` runs registered job functions on a
thread pool inside the API process; :class:`server.training.dispatch.CeleryDispatcher` sends
them to the Celery worker by name (``send_task``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Protocol

from sqlalchemy.orm import Session

log = logging.getLogger(__name__)

RENDER_TRAJECTORY = "recouple.render_trajectory"
_PENDING_KEY = "recouple.pending_jobs"

JobKwargs = Mapping[str, str | int | float | bool | None]


class JobDispatcher(Protocol):
    """Where committed jobs go: a thread pool here, a Celery broker later."""

    def send(self, name: str, kwargs: JobKwargs) -> None:
        """Start job ``name`` with JSON-scalar ``kwargs``; must not block on the job."""
        ...


def enqueue(session: Session, name: str, kwargs: JobKwargs) -> None:
    """Queue a job on ``session``; it is sent after commit and dropped on rollback."""
    session.info.setdefault(_PENDING_KEY, []).append((name, dict(kwargs)))


def take_pending(session: Session) -> list[tuple[str, dict[str, Any]]]:
    """Remove and return the jobs queued on ``session``."""
    pending: list[tuple[str, dict[str, Any]]] = session.info.pop(_PENDING_KEY, [])
    return pending


class ThreadDispatcher:
    """Runs registered job functions on a small in-process thread pool."""

    def __init__(self, jobs: Mapping[str, Callable[..., None]], threads: int = 1) -> None:
        self._jobs = dict(jobs)
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="recouple-job")
        self._futures: list[Future[None]] = []

    def send(self, name: str, kwargs: JobKwargs) -> None:
        """Submit job ``name``; unknown names raise ``KeyError`` at once."""
        func = self._jobs[name]
        future = self._pool.submit(func, **kwargs)
        future.add_done_callback(_log_failure)
        self._futures = [f for f in self._futures if not f.done()] + [future]

    def wait(self, timeout: float | None = None) -> None:
        """Block until every job sent so far has finished (tests, the demo seeding)."""
        for future in list(self._futures):
            future.exception(timeout=timeout)

    def shutdown(self) -> None:
        """Stop accepting jobs and wait for the running ones."""
        self._pool.shutdown(wait=True)


def _log_failure(future: Future[None]) -> None:
    exc = future.exception()
    if exc is not None:
        log.error("background job failed", exc_info=exc)
