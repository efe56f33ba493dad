"""Worker test fixtures: a migrated database (SQLite, and PostgreSQL when configured)."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from recouple_core.encoders.language import LanguageEncoder, load_language_encoder
from server.db.session import make_engine, make_sessionmaker
from tests.server.conftest import clean_db, database_url  # noqa: F401  (shared fixtures)
from tests.services import require_env
from tests.worker.stack import Stack, migrated_database
from worker.jobs.training import JobContext
from worker.settings import WorkerSettings

ENCODER = "hashing:16"


@pytest.fixture
def factory(clean_db: str) -> Iterator[sessionmaker[Session]]:  # noqa: F811
    """Sessions on the test database, emptied after the test."""
    engine = make_engine(clean_db)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture
def worker_settings(clean_db: str, tmp_path: Path) -> WorkerSettings:  # noqa: F811
    """Worker settings on the test database with a private data folder."""
    return WorkerSettings(database_url=clean_db, data_dir=tmp_path / "data")


def hashing_only(spec: str) -> LanguageEncoder:
    """Only the hashing encoder: unit tests never load a language model."""
    assert spec.startswith("hashing:"), spec
    return load_language_encoder(spec)


@pytest.fixture
def ctx(worker_settings: WorkerSettings) -> JobContext:
    """A job context with the hashing encoder and a quick heartbeat."""
    return JobContext(
        data_dir=worker_settings.data_dir,
        load_encoder=hashing_only,
        worker="test-worker",
        heartbeat_seconds=0.2,
        stale_after_seconds=30.0,
    )


@pytest.fixture(params=["embedded", pytest.param("production", marks=pytest.mark.postgres)])
def stack(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Stack]:
    """SQLite + SQLite broker, or PostgreSQL + Redis."""
    queue = f"test-{uuid.uuid4().hex[:8]}"
    if request.param == "embedded":
        with migrated_database(None, tmp_path) as url:
            yield Stack(
                url, tmp_path / "data", f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}", queue
            )
        return
    pg, redis = require_env("RECOUPLE_TEST_DATABASE_URL", "RECOUPLE_TEST_REDIS_URL")
    with migrated_database(pg, tmp_path) as url:
        yield Stack(url, tmp_path / "data", redis, queue)
