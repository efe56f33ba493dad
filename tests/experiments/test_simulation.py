"""``recouple simulate`` through the real API (in process), with training run inline."""

from __future__ import annotations

import argparse
import uuid
from pathlib import Path

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from experiments.simulation.batch_reference import compare
from experiments.simulation.http_loop import Api, add_parser, pair_accuracy, report, simulate
from experiments.simulation.plan import make_plan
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


def test_agreement_is_judged_against_the_batch_runs_spread() -> None:
    batch = [0.80, 0.78, 0.83, 0.81, 0.79]
    close, far = compare([0.82], batch, 100), compare([0.60], batch, 100)
    assert close.agree and not far.agree
    assert close.batch_mean == pytest.approx(0.802)
    assert close.batch_std == pytest.approx(0.01924, abs=1e-4)
    # t(0.995, 4) = 4.604: the 99% prediction interval of one more run.
    assert close.tolerance == pytest.approx(4.604 * 0.01924 * (1 + 1 / 5) ** 0.5, rel=1e-3)
    flat = compare([0.79], [0.8, 0.8, 0.8], 50)  # no spread: two validation pairs' worth
    assert flat.tolerance == pytest.approx(0.04) and flat.agree
    assert not compare([0.75], [0.8, 0.8, 0.8], 50).agree
    with pytest.raises(ValueError, match="2 batch"):
        compare([0.8], [0.8], 50)


def test_bad_sizes_are_refused_naming_the_option() -> None:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    with pytest.raises(ValueError, match="--batch-seeds: must be at least 2"):
        make_plan(parser.parse_args(["simulate", "--batch-seeds", "1"]))
    with pytest.raises(ValueError, match="--hidden"):
        make_plan(parser.parse_args(["simulate", "--hidden", "32,x"]))
    argv = ["simulate", "--size", "tiny", "--seed", "3", "--pairs", "7"]
    plan = make_plan(parser.parse_args(argv))
    assert plan.seeds == (3,) and plan.batch_seeds == (3, 4, 5, 6, 7) and plan.size.pairs == 7


@pytest.mark.sim
@pytest.mark.slow
def test_the_loop_over_http_agrees_with_the_batch_benchmark(clean_db: str, tmp_path: Path) -> None:
    app, token = inline_app(clean_db, tmp_path / "data")
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    # BT-Multi: at this size its seed-to-seed spread is a few points (ReCouPLe-EC's is ~0.1).
    tiny = "--size tiny --method bt-multi --annotators 2 --encoder hashing:16 --workers 1"
    args = parser.parse_args(["simulate", *tiny.split(), "--cache-dir", str(tmp_path)])
    with TestClient(app, base_url="http://testserver/api/v1") as client:
        result = simulate(Api("http://testserver", token, client=client), args)
    print("\n".join(report(result, args)))
    (loop,) = result.loops
    assert loop.answers == 200 and loop.run["status"] == "succeeded"
    assert loop.run["label_snapshot"]["n_holdout"] == 0  # the benchmark's setting: no hold-out
    assert len(result.batch) == 5 and result.counted_val_pairs > 30
    # The batch benchmark learns the task, so a broken loop (near chance) cannot agree with it.
    assert result.agreement.batch_mean > 0.65
    assert result.agreement.agree, report(result, args)
