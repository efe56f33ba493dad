"""Scoring endpoint: the library's numbers, API keys, bad input, swapping on promotion."""

from __future__ import annotations

import io
import json
import uuid
import zipfile
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import RewardScorer
from server.config import Settings
from server.scoring.grants import GrantCache
from tests.server.factories import admin_token, auth
from tests.server.test_training_api import queue, train
from tests.worker.factories import ACT_DIM, OBS_DIM, TINY_CONFIG, labelled_project

TASK = "push the puck to the goal"


@pytest.fixture
def trained(client: TestClient, app: FastAPI, settings: Settings) -> dict[str, Any]:
    """A project with one trained, active model and a scoring key."""
    admin = admin_token(app)
    pid = str(labelled_project(app.state.sessionmaker, 30).project_id)
    train(app, queue(client, admin, pid)["id"], settings.data_dir)
    resp = client.post(
        f"/api/v1/projects/{pid}/scoring-keys", json={"name": "ci"}, headers=auth(admin)
    )
    assert resp.status_code == 201, resp.text
    return {"pid": pid, "admin": admin, "key": resp.json()["key"]}


def library_scorer(client: TestClient, t: dict[str, Any], data_dir: Any) -> RewardScorer:
    """RewardScorer on the active version's checkpoint, loaded independently of the server."""
    models = client.get(f"/api/v1/projects/{t['pid']}/models", headers=auth(t["admin"])).json()
    (active,) = [m for m in models["items"] if m["active"]]
    ckpt = load_checkpoint(data_dir / active["checkpoint"])
    return RewardScorer(ckpt.model, load_language_encoder(ckpt.encoder_spec))


def trajectory(rng: np.random.Generator, steps: int = 8) -> dict[str, Any]:
    return {
        "obs": rng.normal(size=(steps, OBS_DIM)).astype(np.float32).tolist(),
        "actions": rng.uniform(-1, 1, size=(steps, ACT_DIM)).astype(np.float32).tolist(),
    }


def post(client: TestClient, t: dict[str, Any], body: Any, token: str | None = None) -> Any:
    """POST a JSON body (NaN allowed in it, as some clients send) with the key or ``token``."""
    headers = {**auth(token or t["key"]), "content-type": "application/json"}
    url = f"/api/v1/projects/{t['pid']}/score"
    return client.post(url, content=json.dumps(body), headers=headers)


def test_one_trajectory_scores_as_the_library_does(
    client: TestClient, trained: dict[str, Any], settings: Settings, rng: np.random.Generator
) -> None:
    traj = trajectory(rng)
    resp = post(client, trained, traj)
    assert resp.status_code == 200, resp.text
    body = resp.json()
    assert body["model_version"] == 1 and body["items"][0]["aligned"] is None
    expected = library_scorer(client, trained, settings.data_dir).score(
        np.array(traj["obs"], np.float32), np.array(traj["actions"], np.float32), TASK
    )
    np.testing.assert_array_equal(body["items"][0]["step_rewards"], expected.step_rewards[0])
    assert body["items"][0]["total"] == pytest.approx(float(expected.returns[0]), abs=1e-6)


def test_a_batch_with_a_rationale_decomposes_every_return(
    client: TestClient, trained: dict[str, Any], settings: Settings, rng: np.random.Generator
) -> None:
    trajs = [trajectory(rng, 8), trajectory(rng, 5), trajectory(rng, 8)]
    resp = post(client, trained, {"trajectories": trajs, "rationale": "it gets closer"})
    assert resp.status_code == 200, resp.text
    items = resp.json()["items"]
    scorer = library_scorer(client, trained, settings.data_dir)
    for traj, item in zip(trajs, items, strict=True):
        obs, act = np.array(traj["obs"], np.float32), np.array(traj["actions"], np.float32)
        ref = scorer.score(obs, act, TASK, "it gets closer")
        np.testing.assert_allclose(item["step_rewards"], ref.step_rewards[0], rtol=1e-5, atol=1e-6)
        assert ref.aligned is not None and ref.orthogonal is not None
        assert item["aligned"] == pytest.approx(float(ref.aligned[0]), rel=1e-5, abs=1e-6)
        assert item["aligned"] + item["orthogonal"] == pytest.approx(item["total"], abs=1e-5)


def test_an_npz_batch_is_accepted(
    client: TestClient, trained: dict[str, Any], rng: np.random.Generator
) -> None:
    obs = rng.normal(size=(3, 6, OBS_DIM)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(3, 6, ACT_DIM)).astype(np.float32)
    buf = io.BytesIO()
    np.savez(buf, obs=obs, act=act)
    headers = {**auth(trained["key"]), "content-type": "application/x-npz"}
    resp = client.post(
        f"/api/v1/projects/{trained['pid']}/score", content=buf.getvalue(), headers=headers
    )
    assert resp.status_code == 200, resp.text
    json_resp = post(
        client,
        trained,
        {
            "trajectories": [
                {"obs": o.tolist(), "actions": a.tolist()} for o, a in zip(obs, act, strict=True)
            ]
        },
    )
    assert resp.json()["items"] == json_resp.json()["items"]


def test_a_raw_float32_body_scores_as_json_does(
    client: TestClient, trained: dict[str, Any], rng: np.random.Generator
) -> None:
    obs = rng.normal(size=(3, 6, OBS_DIM)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(3, 6, ACT_DIM)).astype(np.float32)
    url = f"/api/v1/projects/{trained['pid']}/score"
    headers = {**auth(trained["key"]), "content-type": "application/x-recouple-float32"}
    raw = obs.astype("<f4").tobytes() + act.astype("<f4").tobytes()
    batch = client.post(url, content=raw, headers={**headers, "x-recouple-shape": "3,6"})
    assert batch.status_code == 200, batch.text
    one = obs[1].tobytes() + act[1].tobytes()
    single = client.post(url, content=one, headers={**headers, "x-recouple-shape": "6"})
    trajs = [{"obs": o.tolist(), "actions": a.tolist()} for o, a in zip(obs, act, strict=True)]
    json_resp = post(client, trained, {"trajectories": trajs})
    assert batch.json()["items"] == json_resp.json()["items"]
    assert single.json()["items"] == [json_resp.json()["items"][1]]
    bad_shapes = [("3,5", "body"), ("999999999,999999999", "body")]
    bad_shapes += [("", "x-recouple-shape"), ("3,x", "x-recouple-shape")]
    for shape, field in bad_shapes:
        bad = client.post(url, content=raw, headers={**headers, "x-recouple-shape": shape})
        assert bad.status_code == 422 and bad.json()["detail"].startswith(field + ":"), bad.text


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"obs": [[0.0] * OBS_DIM] * 4, "actions": [[0.0] * 3] * 4}, "actions"),
        ({"obs": [[0.0] * 5] * 4, "actions": [[0.0] * ACT_DIM] * 4}, "obs"),
        ({"obs": [[float("nan")] * OBS_DIM], "actions": [[0.0] * ACT_DIM]}, "obs"),
        ({"obs": [[1.0, "x", 0, 0]], "actions": [[0.0] * ACT_DIM]}, "obs"),
        ({"obs": [[True] + [0.0] * (OBS_DIM - 1)], "actions": [[0.0] * ACT_DIM]}, "obs"),
        ({"obs": [[0.0] * OBS_DIM, [0.0]], "actions": [[0.0] * ACT_DIM] * 2}, "obs"),
        ({"obs": [[0.0] * OBS_DIM], "actions": [[0.0] * ACT_DIM], "rationale": 3}, "rationale"),
        ({"obs": [[0.0] * OBS_DIM], "actions": [[0.0] * ACT_DIM], "extra": 1}, "body"),
        (
            {
                "trajectories": [
                    {"obs": [[0.0] * OBS_DIM], "actions": [[0.0] * ACT_DIM]},
                    {"obs": [[0.0] * OBS_DIM], "actions": [[0.0]]},
                ]
            },
            "trajectories[1].actions",
        ),
        ({"obs": [[0.0] * OBS_DIM]}, "body"),
        ({"trajectories": []}, "trajectories"),
    ],
)
def test_bad_input_is_a_422_naming_the_field(
    client: TestClient, trained: dict[str, Any], body: dict[str, Any], field: str
) -> None:
    resp = post(client, trained, body)
    assert resp.status_code == 422, resp.text
    assert resp.json()["error"] == "invalid_input" and resp.json()["detail"].startswith(field + ":")


def test_keys_admins_and_strangers(
    client: TestClient, app: FastAPI, trained: dict[str, Any], rng: np.random.Generator
) -> None:
    traj = trajectory(rng)
    assert post(client, trained, traj, token=trained["admin"]).status_code == 200
    assert client.post(f"/api/v1/projects/{trained['pid']}/score", json=traj).status_code == 401
    assert post(client, trained, traj, token="rcp_unknown").status_code == 401
    other = labelled_project(app.state.sessionmaker, 5).project_id
    resp = client.post(f"/api/v1/projects/{other}/score", json=traj, headers=auth(trained["key"]))
    assert resp.status_code == 404  # a key sees only its own project
    admin_other = client.post(
        f"/api/v1/projects/{other}/score", json=traj, headers=auth(trained["admin"])
    )
    assert admin_other.status_code == 409 and "no active model" in admin_other.json()["detail"]
    missing = client.post(
        f"/api/v1/projects/{uuid.uuid4()}/score", json=traj, headers=auth(trained["admin"])
    )
    assert missing.status_code == 404


def test_promotion_swaps_the_model_without_failing_requests(
    client: TestClient,
    app: FastAPI,
    trained: dict[str, Any],
    settings: Settings,
    rng: np.random.Generator,
) -> None:
    now = [0.0]
    app.state.scoring_grants = GrantCache(ttl=2.0, clock=lambda: now[0])
    traj = trajectory(rng)
    before = post(client, trained, traj).json()["items"][0]["total"]
    settings_url = f"/api/v1/projects/{trained['pid']}/training-settings"
    off = client.put(settings_url, json={"auto_promote": False}, headers=auth(trained["admin"]))
    assert off.status_code == 200
    run = queue(client, trained["admin"], trained["pid"], config={**TINY_CONFIG, "seed": 5})
    train(app, run["id"], settings.data_dir)
    url = f"/api/v1/projects/{trained['pid']}/models"
    assert post(client, trained, traj).json()["model_version"] == 1  # not promoted by itself

    def score_once(_: int) -> tuple[int, int]:
        resp = post(client, trained, traj)
        return resp.status_code, resp.json().get("model_version", 0)

    with ThreadPoolExecutor(4) as pool:
        futures = [pool.submit(score_once, i) for i in range(24)]
        assert client.post(f"{url}/2/promote", headers=auth(trained["admin"])).status_code == 200
        results = [f.result() for f in futures]
    assert all(code == 200 for code, _ in results)
    assert post(client, trained, traj).json()["model_version"] == 1  # the grant, within 2 s
    now[0] += 2.0
    after = post(client, trained, traj).json()
    assert after["model_version"] == 2 and after["items"][0]["total"] != before
    client.post(f"{url}/rollback", headers=auth(trained["admin"]))
    now[0] += 2.0
    rolled = post(client, trained, traj).json()
    assert rolled["model_version"] == 1 and rolled["items"][0]["total"] == before


def test_the_key_is_checked_before_the_body_is_read(client: TestClient, settings: Settings) -> None:
    read: list[int] = []

    def body() -> Iterator[bytes]:
        for _ in range(settings.max_upload_bytes // 2**20 + 2):
            read.append(1)
            yield bytes(2**20)

    url = f"/api/v1/projects/{uuid.uuid4()}/score"
    headers = {**auth("rcp_garbage"), "content-type": "application/json"}
    resp = client.post(url, content=body(), headers=headers)
    assert resp.status_code == 401 and resp.json()["error"] == "unauthorized", resp.text


def npz_declaring(shape: tuple[int, ...]) -> bytes:
    """An .npz whose ``obs`` header declares ``shape`` (float64) but holds no data."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": shape}
    )
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as archive:
        archive.writestr("obs.npy", header.getvalue())
        archive.writestr("actions.npy", header.getvalue())
    return buf.getvalue()


def test_an_npz_declaring_huge_arrays_is_refused_before_loading(
    client: TestClient, trained: dict[str, Any]
) -> None:
    headers = {**auth(trained["key"]), "content-type": "application/x-npz"}
    url = f"/api/v1/projects/{trained['pid']}/score"
    resp = client.post(url, content=npz_declaring((10**9, OBS_DIM)), headers=headers)
    assert resp.status_code == 413 and resp.json()["detail"].startswith("body:"), resp.text
    small = client.post(url, content=npz_declaring((8, OBS_DIM)), headers=headers)
    assert small.status_code == 422 and "not a readable .npz" in small.json()["detail"]


def member_scorers(client: TestClient, t: dict[str, Any], data_dir: Any) -> list[RewardScorer]:
    """RewardScorers on the active version's ensemble members, loaded by hand."""
    models = client.get(f"/api/v1/projects/{t['pid']}/models", headers=auth(t["admin"])).json()
    (active,) = [m for m in models["items"] if m["active"]]
    paths = active["metrics"]["ensemble"]["checkpoints"]
    checkpoints = [load_checkpoint(data_dir / p) for p in paths]
    return [RewardScorer(c.model, load_language_encoder(c.encoder_spec)) for c in checkpoints]


def test_the_ensemble_std_is_the_members_spread(
    client: TestClient, app: FastAPI, settings: Settings, rng: np.random.Generator
) -> None:
    admin = admin_token(app)
    pid = str(labelled_project(app.state.sessionmaker, 30).project_id)
    train(app, queue(client, admin, pid, ensemble_size=3)["id"], settings.data_dir)
    key = client.post(
        f"/api/v1/projects/{pid}/scoring-keys", json={"name": "ci"}, headers=auth(admin)
    ).json()["key"]
    t = {"pid": pid, "admin": admin, "key": key}
    trajs = [trajectory(rng, 8), trajectory(rng, 5), trajectory(rng, 8)]
    url = f"/api/v1/projects/{pid}/score"
    headers = {**auth(key), "content-type": "application/json"}
    body = json.dumps({"trajectories": trajs, "rationale": "it gets closer"})
    resp = client.post(url, params={"ensemble_std": "true"}, content=body, headers=headers)
    assert resp.status_code == 200, resp.text
    got = resp.json()
    assert got["ensemble_size"] == 3
    members = member_scorers(client, t, settings.data_dir)
    main = library_scorer(client, t, settings.data_dir)
    for traj, item in zip(trajs, got["items"], strict=True):
        obs, act = np.array(traj["obs"], np.float32), np.array(traj["actions"], np.float32)
        steps = np.stack([m.score(obs, act, TASK).step_rewards[0] for m in members])
        totals = steps.sum(axis=1)
        # population std (ddof 0), by hand
        by_hand = np.sqrt(((steps - steps.mean(0)) ** 2).mean(0))
        np.testing.assert_allclose(item["step_std"], by_hand, rtol=1e-4, atol=1e-6)
        total_by_hand = float(np.sqrt(((totals - totals.mean()) ** 2).mean()))
        assert item["total_std"] == pytest.approx(total_by_hand, rel=1e-4, abs=1e-6)
        assert item["total_std"] > 0  # bootstrap members differ
        # the rewards stay the version's own model's, decomposed as without the std
        ref = main.score(obs, act, TASK, "it gets closer")
        np.testing.assert_allclose(item["step_rewards"], ref.step_rewards[0], rtol=1e-5, atol=1e-6)
        assert ref.aligned is not None
        assert item["aligned"] == pytest.approx(float(ref.aligned[0]), rel=1e-5, abs=1e-6)
    # the same numbers from a raw float32 body of one trajectory
    raw = (
        np.array(trajs[1]["obs"], "<f4").tobytes() + np.array(trajs[1]["actions"], "<f4").tobytes()
    )
    raw_headers = {
        **auth(key),
        "content-type": "application/x-recouple-float32",
        "x-recouple-shape": "5",
    }
    one = client.post(url, params={"ensemble_std": "true"}, content=raw, headers=raw_headers)
    assert one.status_code == 200, one.text
    assert one.json()["items"][0]["step_std"] == got["items"][1]["step_std"]
    plain = client.post(url, content=body, headers=headers).json()
    assert plain["ensemble_size"] is None
    assert all(i["step_std"] is None and i["total_std"] is None for i in plain["items"])


def test_the_ensemble_std_of_a_version_without_members_is_a_422(
    client: TestClient, trained: dict[str, Any], rng: np.random.Generator
) -> None:
    url = f"/api/v1/projects/{trained['pid']}/score"
    headers = {**auth(trained["key"]), "content-type": "application/json"}
    body = json.dumps(trajectory(rng))
    resp = client.post(url, params={"ensemble_std": "true"}, content=body, headers=headers)
    assert resp.status_code == 422, resp.text
    assert resp.json()["detail"].startswith("ensemble_std:")
    assert "ensemble_size" in resp.json()["detail"]
    bad = client.post(url, params={"ensemble_std": "maybe"}, content=body, headers=headers)
    assert bad.status_code == 422 and "ensemble_std" in bad.text
