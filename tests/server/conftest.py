"""Server test fixtures: a migrated database (SQLite, and PostgreSQL when configured), the app."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.base import Base
from server.db.session import make_engine, make_sessionmaker
from server.jobs import RENDER_TRAJECTORY, JobKwargs
from server.main import create_app
from server.rendering import StateRenderer, make_render_job
from tests.services import require_env

ROOT = Path(__file__).resolve().parents[2]
PG_ENV = "RECOUPLE_TEST_DATABASE_URL"


def alembic_config(url: str) -> Config:
    """An Alembic config pointing at ``url`` (env.py reads it from ``attributes``)."""
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.attributes["sqlalchemy.url"] = url
    return cfg


def _pg_schema_url(base_url: str, schema: str) -> str:
    url = sa.make_url(base_url)
    return url.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(
        hide_password=False
    )


@contextmanager
def migrated_pg_schema(base_url: str, prefix: str) -> Iterator[str]:
    """A private, migrated PostgreSQL schema (URL with its search_path), dropped afterwards."""
    schema = f"{prefix}_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(base_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.exec_driver_sql(f"CREATE SCHEMA {schema}")
    url = _pg_schema_url(base_url, schema)
    try:
        command.upgrade(alembic_config(url), "head")
        yield url
    finally:
        with admin.connect() as conn:
            conn.exec_driver_sql(f"DROP SCHEMA {schema} CASCADE")
        admin.dispose()


@pytest.fixture(
    scope="session",
    params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)],
)
def database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """A freshly migrated database; PostgreSQL tests get a private schema dropped at the end."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'test.db'}"
        command.upgrade(alembic_config(url), "head")
        yield url
        return
    (base,) = require_env(PG_ENV)
    with migrated_pg_schema(base, "srv_test") as url:
        yield url


@pytest.fixture
def pg_settings(tmp_path: Path) -> Iterator[Settings]:
    """Settings on a private, migrated PostgreSQL schema of this test alone (its planner
    statistics its own)."""
    (base,) = require_env(PG_ENV)
    with migrated_pg_schema(base, "alone") as url:
        yield Settings(database_url=url, data_dir=tmp_path / "data", seed=0)


@pytest.fixture
def clean_db(database_url: str) -> Iterator[str]:
    """The database, emptied after the test."""
    yield database_url
    engine = make_engine(database_url)
    with engine.begin() as conn:
        for table in reversed(Base.metadata.sorted_tables):
            conn.execute(table.delete())
    engine.dispose()


class InlineDispatcher:
    """Runs jobs synchronously when sent (after commit), so tests see their effect at once."""

    def __init__(self, jobs: Mapping[str, Callable[..., None]]) -> None:
        self.jobs = dict(jobs)
        self.sent: list[tuple[str, dict[str, Any]]] = []

    def send(self, name: str, kwargs: JobKwargs) -> None:
        """Record and run the job."""
        self.sent.append((name, dict(kwargs)))
        self.jobs[name](**kwargs)


def fake_renderer(simulator: str, states: np.ndarray, size: int) -> np.ndarray:
    """Frames whose brightness follows the first state coordinate (no simulator needed)."""
    level = np.clip(np.abs(states[:, 0]) * 40, 0, 255).astype(np.uint8)
    return np.broadcast_to(level[:, None, None, None], (len(states), size, size, 3)).copy()


@pytest.fixture
def settings(clean_db: str, tmp_path: Path) -> Settings:
    """Settings for one test: its own data folder, seeded side randomisation."""
    return Settings(database_url=clean_db, data_dir=tmp_path / "data", seed=0)


def build_app(settings: Settings, renderer: StateRenderer = fake_renderer) -> FastAPI:
    """The app with renders run inline after each commit."""
    engine = make_engine(settings.resolved_database_url)
    jobs = {RENDER_TRAJECTORY: make_render_job(make_sessionmaker(engine), settings, renderer)}
    return create_app(settings, dispatcher=InlineDispatcher(jobs))


@pytest.fixture
def app(settings: Settings) -> FastAPI:
    """The app under test."""
    return build_app(settings)


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    """An HTTP client for the app (lifespan run)."""
    with TestClient(app) as c:
        yield c
