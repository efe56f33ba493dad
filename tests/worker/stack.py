"""A full stack for worker tests: migrated database, API app sending to a real broker."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.session import make_engine, make_sessionmaker
from server.jobs import RENDER_TRAJECTORY
from server.main import create_app
from server.registry.service import EVALUATE_MODEL
from server.rendering import make_render_job
from server.training.dispatch import CeleryDispatcher
from server.training.service import TRAIN_REWARD_MODEL
from tests.server.conftest import (
    InlineDispatcher,
    alembic_config,
    fake_renderer,
    migrated_pg_schema,
)
from tests.server.factories import auth, labelling_setup, next_query


@dataclass(frozen=True)
class Stack:
    """Where the test's service lives."""

    database_url: str
    data_dir: Path
    broker_url: str
    queue: str


@contextmanager
def migrated_database(base_pg_url: str | None, tmp: Path) -> Iterator[str]:
    """A SQLite file, or a private PostgreSQL schema when ``base_pg_url`` is given."""
    if base_pg_url is None:
        url = f"sqlite:///{tmp / 'studio.db'}"
        command.upgrade(alembic_config(url), "head")
        yield url
        return
    with migrated_pg_schema(base_pg_url, "wrk_test") as url:
        yield url


def api_app(stack: Stack, *, renders_in_worker: bool = False) -> FastAPI:
    """The API sending training jobs to the stack's broker; renders run inline unless
    ``renders_in_worker`` (then they go to the broker too, as under ``recouple serve``)."""
    settings = Settings(database_url=stack.database_url, data_dir=stack.data_dir, seed=0)
    factory = make_sessionmaker(make_engine(stack.database_url))
    renders = InlineDispatcher(
        {RENDER_TRAJECTORY: make_render_job(factory, settings, fake_renderer)}
    )
    routed = [TRAIN_REWARD_MODEL, EVALUATE_MODEL]
    if renders_in_worker:
        routed.append(RENDER_TRAJECTORY)
    dispatcher = CeleryDispatcher(stack.broker_url, renders, routed=routed, queue=stack.queue)
    return create_app(settings, dispatcher=dispatcher)


def label_through_api(client: TestClient, app: FastAPI, n_pairs: int = 16) -> tuple[str, str]:
    """(admin token, project id) of a project whose annotator answered every pair."""
    admin, pid, annotator = labelling_setup(client, app, n_traj=3, n_pairs=n_pairs)
    rng = np.random.default_rng(0)
    while (query := next_query(client, annotator, pid)["query"]) is not None:
        choice = str(rng.choice(["left", "right", "left", "equal"]))
        body: dict[str, Any] = {"choice": choice, "rationale": "the puck gets closer to the goal"}
        resp = client.post(
            f"/api/v1/queries/{query['query_id']}/annotation", json=body, headers=auth(annotator)
        )
        assert resp.status_code == 201, resp.text
    return admin, pid
