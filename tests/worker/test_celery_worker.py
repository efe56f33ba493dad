"""A real Celery worker subprocess: labels in → a trained, registered model → scores out.

Embedded stack: SQLite database and the SQLite broker. Production stack: PostgreSQL and Redis
(``RECOUPLE_TEST_DATABASE_URL`` and ``RECOUPLE_TEST_REDIS_URL``, set by scripts/test.sh and CI).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import RewardScorer
from tests.server.factories import auth
from tests.server.test_training_api import RUN_BODY
from tests.worker.live import celery_worker, wait_for, worker_env
from tests.worker.stack import Stack, api_app, label_through_api

pytestmark = pytest.mark.slow


def run_status(client: TestClient, admin: str, run_id: str) -> dict[str, Any] | None:
    """The run once it has finished, else None."""
    run: dict[str, Any] = client.get(f"/api/v1/training-runs/{run_id}", headers=auth(admin)).json()
    return run if run["status"] in ("succeeded", "failed") else None


def test_labels_in_model_trained_and_registered_scores_out(stack: Stack, tmp_path: Path) -> None:
    app = api_app(stack)
    log = tmp_path / "worker.log"
    env = worker_env(stack.database_url, stack.data_dir, stack.broker_url, stack.queue)
    pool = "solo" if stack.broker_url.startswith("sqla") else "prefork"  # both pools covered
    with TestClient(app) as client, celery_worker(env, log, pool):
        admin, pid = label_through_api(client, app)
        # The one test on the real bundled MiniLM encoder (the others hash words).
        run_body = {**RUN_BODY, "encoder": "minilm" if pool == "solo" else "hashing:16"}
        url = f"/api/v1/projects/{pid}/training-runs"
        resp = client.post(url, json=run_body, headers=auth(admin))
        assert resp.status_code == 202, resp.text
        run = wait_for(lambda: run_status(client, admin, resp.json()["id"]), 240, "the run", log)
        assert run["status"] == "succeeded", run
        assert run["attempts"] == 1 and run["label_snapshot"]["count"] == 16
        models = client.get(f"/api/v1/projects/{pid}/models", headers=auth(admin)).json()
        assert models["active_version"] == 1
        key = client.post(
            f"/api/v1/projects/{pid}/scoring-keys", json={"name": "t"}, headers=auth(admin)
        ).json()["key"]
        rng = np.random.default_rng(3)
        obs, act = (
            rng.normal(size=(12, 4)).astype(np.float32),
            rng.uniform(-1, 1, size=(12, 2)).astype(np.float32),
        )
        body = {"obs": obs.tolist(), "actions": act.tolist()}
        scored = client.post(f"/api/v1/projects/{pid}/score", json=body, headers=auth(key))
        assert scored.status_code == 200, scored.text
    ckpt = load_checkpoint(stack.data_dir / models["items"][0]["checkpoint"])
    assert ckpt.encoder_spec == ("minilm" if pool == "solo" else "hashing:16")
    expected = RewardScorer(ckpt.model, load_language_encoder(ckpt.encoder_spec)).score(
        obs, act, "push the puck to the goal"
    )
    np.testing.assert_array_equal(
        scored.json()["items"][0]["step_rewards"], expected.step_rewards[0]
    )
