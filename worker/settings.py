"""The worker's settings: the service's (database, broker, data dir), plus the result backend
and the training-run policy."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field

from server.config import Settings


class WorkerSettings(Settings):
    """``RECOUPLE_*`` variables read by the worker (and by the API's Celery dispatcher)."""

    result_backend: str = Field(
        default="", description="Celery results; empty means SQLite in data_dir/results.sqlite3"
    )
    broker_polling_interval: float = Field(default=0.1, gt=0, description="SQLite broker poll")
    encoder_cache_dir: Path | None = Field(default=None, description="text embedding cache")
    training_soft_time_limit: int = Field(default=3600, gt=0, description="seconds per attempt")
    render_soft_time_limit: int = Field(default=600, gt=0, description="seconds per render")
    heartbeat_seconds: float = Field(default=5.0, gt=0, description="running-run heartbeat")
    stale_after_seconds: float = Field(
        default=60.0, gt=0, description="a running run without a heartbeat this long is lost"
    )
    redispatch_seconds: float = Field(
        default=60.0, gt=0, description="resend a queued run not started after this long"
    )
    relay_seconds: float = Field(default=5.0, gt=0, description="outbox/trigger sweep period")

    @property
    def resolved_result_backend(self) -> str:
        """The configured result backend, or a SQLite file."""
        if self.result_backend:
            return self.result_backend
        return f"db+sqlite:///{(self.data_dir / 'results.sqlite3').resolve()}"

    @property
    def models_dir(self) -> Path:
        """Checkpoints: ``models/<project id>/<run id>/`` (shared storage in production)."""
        return self.data_dir / "models"


@lru_cache
def get_worker_settings() -> WorkerSettings:
    """The process-wide worker settings, read once."""
    return WorkerSettings()
