"""Sending jobs to Celery by name, from the API process (which never imports the worker).

:class:`CeleryDispatcher` implements :class:`server.jobs.JobDispatcher`: the jobs named in
``routed`` (training, evaluation and renders by default) go to the broker with ``send_task``;
others go to ``fallback``. A send that fails (broker down) raises; the unit of work logs it and
the run stays ``queued`` (the trajectory ``pending``) in the database, where the worker's relay
finds and resends it.
"""

from __future__ import annotations

from collections.abc import Iterable

from celery import Celery

from server.jobs import RENDER_TRAJECTORY, JobDispatcher, JobKwargs
from server.registry.service import EVALUATE_MODEL
from server.training.service import TRAIN_REWARD_MODEL


class CeleryDispatcher:
    """Routes named jobs to a Celery broker and the rest to ``fallback``."""

    def __init__(
        self,
        broker_url: str,
        fallback: JobDispatcher,
        routed: Iterable[str] = (TRAIN_REWARD_MODEL, EVALUATE_MODEL, RENDER_TRAJECTORY),
        queue: str = "recouple",
        connect_timeout: float = 2.0,
    ) -> None:
        self.app = Celery("recouple-api", broker=broker_url, set_as_current=False)
        self.app.conf.update(task_serializer="json", broker_connection_timeout=connect_timeout)
        self.fallback = fallback
        self.routed = frozenset(routed)
        self.queue = queue

    def send(self, name: str, kwargs: JobKwargs) -> None:
        """Publish job ``name`` (one quick try: the relay covers a broker outage)."""
        if name not in self.routed:
            self.fallback.send(name, kwargs)
            return
        self.app.send_task(name, kwargs=dict(kwargs), queue=self.queue, retry=False)
