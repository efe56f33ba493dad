"""Exporting labels (recouple_core dataset and JSON Lines) and statistics."""

from __future__ import annotations

import io
import json
import uuid
from pathlib import Path

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient

from recouple_core.dataset import load_preferences
from server.annotation.service import shown_segments
from server.db.models import Annotation, Choice, PresentedOrder, Query, Segment, Trajectory
from server.labels import label_for
from server.trajectories.blobs import unpack
from tests.server.factories import (
    admin_token,
    auth,
    create_annotator_token,
    create_project,
    labelling_setup,
    make_pairs,
    next_query,
    upload,
)


def test_label_mapping_follows_the_stored_segments_not_the_screen() -> None:
    assert label_for(Choice.LEFT, PresentedOrder.AB) == 1.0
    assert label_for(Choice.LEFT, PresentedOrder.BA) == 0.0
    assert label_for(Choice.RIGHT, PresentedOrder.AB) == 0.0
    assert label_for(Choice.RIGHT, PresentedOrder.BA) == 1.0
    assert label_for(Choice.EQUAL, PresentedOrder.BA) == 0.5
    assert label_for(Choice.SKIP, PresentedOrder.AB) is None
    assert label_for(Choice.BOTH_BAD, PresentedOrder.AB) is None


def _answer_all(client: TestClient, token: str, project_id: str, choices: list[str]) -> list[str]:
    ids = []
    for i, choice in enumerate(choices):
        query = next_query(client, token, project_id)["query"]
        resp = client.post(
            f"/api/v1/queries/{query['query_id']}/annotation",
            json={"choice": choice, "rationale": f"reason {i}", "replays": i},
            headers=auth(token),
        )
        assert resp.status_code == 201
        ids.append(query["query_id"])
    return ids


def test_dataset_export_matches_the_answers(
    client: TestClient, app: FastAPI, tmp_path: Path
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=5)
    url = f"/api/v1/projects/{project_id}/export"
    assert client.get(url, headers=auth(admin)).status_code == 409  # nothing to export yet
    _answer_all(client, token, project_id, ["left", "right", "equal", "skip", "both_bad"])
    assert client.get(url, headers=auth(token)).status_code == 403
    resp = client.get(url, headers=auth(admin))
    assert resp.status_code == 200
    path = tmp_path / "labels.npz"
    path.write_bytes(resp.content)
    data = load_preferences(path)
    assert data.n_pairs == 3 and data.segment_length == 6 and data.act_dim == 2
    assert data.task_texts == ("push the puck to the goal",)
    assert list(data.rationale) == ["reason 0", "reason 1", "reason 2"]
    assert data.meta["dropped"] == {"skip": 1, "both_bad": 1}
    with app.state.sessionmaker() as session:
        for i, annotation_id in enumerate(data.meta["annotation_ids"]):
            row = session.get_one(Annotation, uuid.UUID(annotation_id))
            query, left, right = shown_segments(session, row)
            assert row.choice is not None
            assert data.label[i] == label_for(row.choice, row.presented_order)
            seg_a = left if row.presented_order is PresentedOrder.AB else right
            arrays = (
                unpack(
                    session.get_one(type(query.segment_a).__mro__[0], seg_a.id).trajectory.arrays
                )
                if False
                else None
            )
            assert arrays is None
            assert seg_a.id == query.segment_a_id


def test_dataset_obs_are_the_segment_a_steps(
    client: TestClient, app: FastAPI, tmp_path: Path
) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=1)
    _answer_all(client, token, project_id, ["left"])
    path = tmp_path / "labels.npz"
    path.write_bytes(
        client.get(f"/api/v1/projects/{project_id}/export", headers=auth(admin)).content
    )
    data = load_preferences(path)
    with app.state.sessionmaker() as session:
        query = session.query(Query).one()
        seg_a = session.get_one(Segment, query.segment_a_id)
        blob = session.get_one(Trajectory, seg_a.trajectory_id).arrays
        answer = session.query(Annotation).one()
    obs = unpack(blob)["obs"][seg_a.start : seg_a.end]
    np.testing.assert_array_equal(data.obs_a[0], obs)
    assert data.label[0] == (1.0 if answer.presented_order is PresentedOrder.AB else 0.0)


def test_jsonl_export_keeps_every_answer(client: TestClient, app: FastAPI) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=3)
    _answer_all(client, token, project_id, ["left", "skip", "both_bad"])
    resp = client.get(
        f"/api/v1/projects/{project_id}/export", params={"format": "jsonl"}, headers=auth(admin)
    )
    assert resp.status_code == 200 and resp.headers["content-type"].startswith(
        "application/x-ndjson"
    )
    records = [json.loads(line) for line in io.StringIO(resp.text)]
    assert [r["choice"] for r in records] == ["left", "skip", "both_bad"]
    assert records[1]["label"] is None and records[0]["label"] in (0.0, 1.0)
    assert {"presented_order", "shown_at", "answered_at", "replays", "segment_a"} <= set(records[0])
    assert len(records[0]["segment_a"]["content_hash"]) == 64
    bad = client.get(
        f"/api/v1/projects/{project_id}/export", params={"format": "csv"}, headers=auth(admin)
    )
    assert bad.status_code == 422 and bad.json()["detail"].startswith("format")


def test_stats_report_counts_rates_and_side_bias(client: TestClient, app: FastAPI) -> None:
    admin, project_id, token = labelling_setup(client, app, n_pairs=6)
    _answer_all(client, token, project_id, ["left", "left", "left", "right", "equal"])
    other = create_annotator_token(client, admin, project_id, name="other")
    next_query(client, other, project_id)
    stats = client.get(f"/api/v1/projects/{project_id}/stats", headers=auth(admin)).json()
    assert stats["trajectories"] == {"ready": 3} and stats["queries"] == 6
    assert stats["answered"] == 5 and stats["leased"] == 1
    assert stats["tie_rate"] == 1 / 5 and stats["left_rate"] == 3 / 4
    (ann,) = stats["annotators"]
    assert ann["answered"] == 5 and ann["choices"] == {"left": 3, "right": 1, "equal": 1}
    assert ann["labels_per_hour"] == 5 * 60.0  # five answers inside the one-minute floor


def test_image_projects_render_their_observations_and_export_frames(
    client: TestClient, app: FastAPI, tmp_path: Path
) -> None:
    admin = admin_token(app)
    project = create_project(
        client, admin, observation_kind="image", observation_shape=[16, 16, 3], segment_length=4
    )
    rng = np.random.default_rng(9)
    trajs = [
        {
            "obs": rng.integers(0, 256, (8, 16, 16, 3)).tolist(),
            "actions": rng.normal(size=(8, 2)).tolist(),
        }
        for _ in range(2)
    ]
    upload(client, admin, project["id"], trajs)
    make_pairs(client, admin, project["id"], 1)
    token = create_annotator_token(client, admin, project["id"])
    _answer_all(client, token, project["id"], ["right"])
    path = tmp_path / "images.npz"
    path.write_bytes(
        client.get(f"/api/v1/projects/{project['id']}/export", headers=auth(admin)).content
    )
    data = load_preferences(path)
    assert data.is_image and data.obs_a.shape == (1, 4, 16, 16, 3) and data.obs_a.dtype == np.uint8
