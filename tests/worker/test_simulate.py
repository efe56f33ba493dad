"""``recouple simulate`` through the real API (in process), with training run inline."""

from __future__ import annotations

import argparse
import uuid
from pathlib import Path

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.models import Role
from server.db.session import make_engine, make_sessionmaker, unit_of_work
from server.jobs import RENDER_TRAJECTORY
from server.main import create_app
from server.projects.service import create_annotator
from server.rendering import make_render_job
from server.training.service import TRAIN_REWARD_MODEL
from tests.server.conftest import InlineDispatcher, fake_renderer
from tests.worker.conftest import hashing_only
from worker.jobs.training import JobContext, run_training
from worker.simulate import Api, pair_accuracy, register, simulate


def test_pair_accuracy_excludes_ties_and_counts_tied_predictions_wrong() -> None:
    label = np.array([1.0, 0.0, 0.5, 1.0])
    assert pair_accuracy(
        np.array([2.0, 0.0, 9.0, 1.0]), np.array([1.0, 1.0, 0.0, 1.0]), label
    ) == pytest.approx(2 / 3)


def inline_app(database_url: str, data_dir: Path) -> tuple[FastAPI, str]:
    """The API with renders and training run inline after commit, and an admin token."""
    settings = Settings(database_url=database_url, data_dir=data_dir, seed=0)
    factory = make_sessionmaker(make_engine(database_url))
    ctx = JobContext(data_dir=data_dir, load_encoder=hashing_only)

    def train(run_id: str) -> None:
        run_training(factory, uuid.UUID(run_id), ctx)

    render = make_render_job(factory, settings, fake_renderer)
    app = create_app(
        settings,
        dispatcher=InlineDispatcher({RENDER_TRAJECTORY: render, TRAIN_REWARD_MODEL: train}),
    )
    with unit_of_work(factory, InlineDispatcher({})) as session:
        _, token = create_annotator(session, "admin", Role.ADMIN, None)
    return app, token


@pytest.mark.sim
@pytest.mark.slow
def test_the_loop_over_http_agrees_with_the_batch_benchmark(clean_db: str, tmp_path: Path) -> None:
    app, token = inline_app(clean_db, tmp_path / "data")
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    small = "--episodes 6 --val-episodes 3 --max-steps 60 --segment 16 --pairs 40 --val-pairs 30"
    tiny = "--annotators 3 --max-updates 60 --hidden 32,32 --encoder hashing:16"
    args = parser.parse_args(["simulate", *small.split(), *tiny.split()])
    with TestClient(app, base_url="http://testserver/api/v1") as client:
        result = simulate(Api("http://testserver", token, client=client), args)
    assert result.answers == 40 and result.run["status"] == "succeeded"
    assert result.run["label_snapshot"]["count"] <= 40  # skips are not labels
    assert result.http_accuracy == result.batch_accuracy  # same data, split, order and seed
    assert 0.0 < result.http_accuracy <= 1.0
