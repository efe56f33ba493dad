"""Excluding flagged annotators: the training snapshot and the exports change, the rows do not."""

from __future__ import annotations

import io
import random
import uuid
from datetime import timedelta

import numpy as np
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.db.models import Annotation, Annotator, PresentedOrder
from tests.server.factories import auth, create_annotator_token, labelling_setup, next_query
from worker.jobs.snapshot import take_snapshot

N_PAIRS = 24


def _label_all(client: TestClient, app: FastAPI, token: str, project_id: str, name: str) -> None:
    """Answer every open pair: ``good`` prefers A, ``lefty`` always picks left."""
    for _ in range(N_PAIRS):
        query_id = next_query(client, token, project_id)["query"]["query_id"]
        with app.state.sessionmaker() as session:
            order = session.scalars(
                sa.select(Annotation.presented_order)
                .join(Annotator, Annotator.id == Annotation.annotator_id)
                .where(Annotator.name == name, Annotation.choice.is_(None))
            ).one()
        choice = "left" if name == "lefty" or order is PresentedOrder.AB else "right"
        resp = client.post(
            f"/api/v1/queries/{query_id}/annotation",
            json={"choice": choice, "rationale": "closer"},
            headers=auth(token),
        )
        assert resp.status_code == 201, resp.text


def _watched(app: FastAPI) -> None:
    """Give every answer a plausible viewing time (the test client answers at once)."""
    rng = random.Random(0)
    with app.state.sessionmaker() as session, session.begin():
        for row in session.scalars(sa.select(Annotation)):
            assert row.answered_at is not None
            row.shown_at = row.answered_at - timedelta(seconds=rng.uniform(6, 10))


def _snapshot_ids(app: FastAPI, project_id: str) -> tuple[int, list[str]]:
    with app.state.sessionmaker() as session:
        snap = take_snapshot(session, uuid.UUID(project_id), 0.25, fps=20)
    return snap.record["count"], snap.record["excluded_annotators"]


def test_exclusion_changes_the_snapshot_and_exports_not_the_stored_labels(
    client: TestClient, app: FastAPI
) -> None:
    admin, project_id, good = labelling_setup(
        client, app, n_traj=5, n_pairs=N_PAIRS, required_annotations=2
    )
    lefty = create_annotator_token(client, admin, project_id, name="lefty")
    settings_url = f"/api/v1/projects/{project_id}/quality-settings"
    body = {"gold_rate": 0, "repeat_rate": 0, "exclude_flagged": False}
    assert client.put(settings_url, json=body, headers=auth(admin)).status_code == 200
    _label_all(client, app, good, project_id, "ann")
    _label_all(client, app, lefty, project_id, "lefty")
    _watched(app)
    report = client.get(f"/api/v1/projects/{project_id}/quality", headers=auth(admin)).json()
    flagged = {a["name"]: [f["kind"] for f in a["flags"]] for a in report["annotators"]}
    assert flagged == {"ann": [], "lefty": ["side_bias"]}
    lefty_id = next(a["annotator_id"] for a in report["annotators"] if a["name"] == "lefty")

    assert _snapshot_ids(app, project_id) == (2 * N_PAIRS, [])
    body["exclude_flagged"] = True
    assert client.put(settings_url, json=body, headers=auth(admin)).status_code == 200
    assert _snapshot_ids(app, project_id) == (N_PAIRS, [lefty_id])
    with app.state.sessionmaker() as session:
        stored = session.scalar(sa.select(sa.func.count()).where(Annotation.choice.is_not(None)))
    assert stored == 2 * N_PAIRS

    export = f"/api/v1/projects/{project_id}/export"
    npz = np.load(io.BytesIO(client.get(export, headers=auth(admin)).content), allow_pickle=False)
    assert len(npz["label"]) == N_PAIRS and np.all(npz["label"] == 1.0)  # "ann" prefers A
    lines = client.get(export, params={"format": "jsonl"}, headers=auth(admin)).text.splitlines()
    assert len(lines) == N_PAIRS and lefty_id not in "".join(lines)
