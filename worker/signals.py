"""Worker lifecycle hooks: the relay (started when ready, stopped on shutdown), and a clean
database engine in every forked pool process."""

from __future__ import annotations

from typing import Any

from celery.signals import worker_process_init, worker_ready, worker_shutdown

from worker.relay import Relay
from worker.resources import reset_after_fork, session_factory
from worker.settings import get_worker_settings

_relays: list[Relay] = []


@worker_ready.connect
def start_relay(sender: Any, **_: Any) -> None:
    """Start this worker's relay thread (sending through the worker's own app)."""
    app = sender.app

    def send(name: str, kwargs: dict[str, Any]) -> None:
        app.send_task(name, kwargs=kwargs)

    relay = Relay(session_factory(), get_worker_settings(), send)
    relay.start()
    _relays.append(relay)


@worker_shutdown.connect
def stop_relay(**_: Any) -> None:
    """Stop the relay threads of this process."""
    while _relays:
        _relays.pop().stop()


@worker_process_init.connect
def reset_pool_process(**_: Any) -> None:
    """A pool process starts with no database engine of its own."""
    reset_after_fork()
