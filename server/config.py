"""Service settings, read from the environment (prefix ``RECOUPLE_``) or a ``.env`` file."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the API, the render jobs and (later) the worker are configured by."""

    model_config = SettingsConfigDict(env_prefix="RECOUPLE_", env_file=".env", extra="ignore")

    database_url: str = Field(
        default="", description="SQLAlchemy URL; empty means SQLite in data_dir/recouple.db"
    )
    data_dir: Path = Field(default=Path("data"), description="videos, frames and exports")
    max_upload_bytes: int = Field(default=64 * 1024 * 1024, gt=0)
    max_decoded_bytes: int = Field(
        default=256 * 1024 * 1024, gt=0, description="what the arrays of an .npz body may expand to"
    )
    max_trajectory_steps: int = Field(default=5000, gt=0)
    max_json_bytes: int = Field(
        default=1024 * 1024,
        gt=0,
        description="the largest body of a write route other than uploads and /score",
    )
    scoring_cache_seconds: float = Field(
        default=2.0,
        ge=0,
        le=60,
        description="how long /score trusts a key's project and active model without the database",
    )
    scoring_fast_path: bool = Field(
        default=True,
        description="answer a cached key's plain /score request below FastAPI (same answers)",
    )
    label_fast_path: bool = Field(
        default=True,
        description="answer a known token's next-query and submit below FastAPI (same answers)",
    )
    label_inline_writes: bool = Field(
        default=True,
        description="SQLite: the fast path runs a label's transaction on the event loop while "
        "the write gate is free (no thread hop; the fsync still waits off the loop)",
    )
    label_db_threads: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="PostgreSQL: the worker threads the fast path's labelling units of work "
        "share (more threads queue for the interpreter; default: from the database's round "
        "trip measured at start, 3 on the same host and more for a distant one)",
    )
    label_leases_first: bool = Field(
        default=True,
        description="PostgreSQL: a waiting next-query gets the fast path's next free thread "
        "before a waiting answer (the page sends answers from its outbox in the background)",
    )
    label_answer_threads: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="PostgreSQL, with label_leases_first: how many of label_db_threads answers "
        "may hold at once (default: half, at least one; the others are the next-queries' alone)",
    )
    label_answer_max_wait: float = Field(
        default=0.5,
        gt=0,
        le=60,
        description="PostgreSQL, with label_leases_first: seconds after which a waiting answer "
        "goes before the leases",
    )
    lease_seconds: int = Field(default=600, gt=0, description="how long a served query is held")
    video_fps: int = Field(default=20, gt=0, le=120)
    render_threads: int = Field(default=1, ge=1, le=16)
    render_in_api: bool = Field(
        default=False,
        description="`recouple serve`: render on the API's threads, not in the Celery worker",
    )
    broker_url: str = Field(
        default="", description="Celery broker; empty means SQLite in data_dir/broker.sqlite3"
    )
    queue: str = Field(default="recouple", description="the Celery queue tasks are sent to")
    seed: int | None = Field(default=None, description="seeds side randomisation (tests)")
    web_dir: Path = Field(default=Path(__file__).resolve().parent.parent / "web")
    cookie_secure: bool = False

    @property
    def resolved_database_url(self) -> str:
        """The configured URL, or the default SQLite file under ``data_dir``."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'recouple.db').resolve()}"

    @property
    def resolved_broker_url(self) -> str:
        """The configured broker, or the SQLAlchemy transport on a SQLite file."""
        if self.broker_url:
            return self.broker_url
        return f"sqla+sqlite:///{(self.data_dir / 'broker.sqlite3').resolve()}"

    @property
    def video_dir(self) -> Path:
        """Rendered MP4 files, named by content hash."""
        return self.data_dir / "videos"

    @property
    def frames_dir(self) -> Path:
        """Uploaded frame stacks, named by content hash."""
        return self.data_dir / "frames"

    @property
    def export_dir(self) -> Path:
        """Temporary dataset exports."""
        return self.data_dir / "exports"


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings, read once."""
    return Settings()
