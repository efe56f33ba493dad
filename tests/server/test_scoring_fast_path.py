"""The scoring hot path below FastAPI: the route's answers, byte for byte, and only its cases."""

from __future__ import annotations

import io
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.config import Settings
from tests.server.conftest import build_app
from tests.server.factories import auth
from tests.server.test_scoring_api import TASK, library_scorer, trained  # noqa: F401 - fixture
from tests.worker.factories import ACT_DIM, OBS_DIM


def served(app: FastAPI) -> int:
    """Requests the fast path has answered so far."""
    return int(app.state.scoring_fast_path.served)


def bodies(rng: np.random.Generator) -> dict[str, tuple[dict[str, str], bytes]]:
    """The same two 6-step trajectories as each content type: (headers, body)."""
    obs = rng.normal(size=(2, 6, OBS_DIM)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(2, 6, ACT_DIM)).astype(np.float32)
    npz = io.BytesIO()
    np.savez(npz, obs=obs, act=act)
    trajs = [{"obs": o.tolist(), "actions": a.tolist()} for o, a in zip(obs, act, strict=True)]
    raw = obs.astype("<f4").tobytes() + act.astype("<f4").tobytes()
    return {
        "json, one": (
            {"content-type": "application/json"},
            json.dumps({"obs": trajs[0]["obs"], "actions": trajs[0]["actions"]}).encode(),
        ),
        "json, batch": (
            {"content-type": "application/json"},
            json.dumps({"trajectories": trajs, "rationale": "it gets closer"}).encode(),
        ),
        "float32": (
            {"content-type": "application/x-recouple-float32", "x-recouple-shape": "2,6"},
            raw,
        ),
        "npz": ({"content-type": "application/x-npz"}, npz.getvalue()),
    }


def plain_request(
    trained: dict[str, Any],  # noqa: F811 - the fixture's value
    rng: np.random.Generator,
) -> tuple[str, dict[str, str], bytes]:
    """(URL, headers with the project's key, body) of one plain JSON trajectory."""
    headers, body = bodies(rng)["json, one"]
    url = f"/api/v1/projects/{trained['pid']}/score"
    return url, {**auth(trained["key"]), **headers}, body


@pytest.mark.parametrize("kind", ["json, one", "json, batch", "float32", "npz"])
def test_a_known_key_is_answered_below_fastapi_with_the_routes_bytes(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
    kind: str,
) -> None:
    headers, body = bodies(rng)[kind]
    url = f"/api/v1/projects/{trained['pid']}/score"
    headers = {**auth(trained["key"]), **headers}
    first = client.post(url, content=body, headers=headers)  # the route: it fills the grant
    before = served(app)
    second = client.post(url, content=body, headers=headers)
    assert served(app) == before + 1
    assert first.status_code == second.status_code == 200, second.text
    assert second.content == first.content
    assert second.headers["content-type"] == first.headers["content-type"] == "application/json"
    if kind == "json, one":
        obs, act = (np.array(v, np.float32) for v in json.loads(body).values())
        expected = library_scorer(client, trained, settings.data_dir).score(obs, act, TASK)
        np.testing.assert_array_equal(
            second.json()["items"][0]["step_rewards"], expected.step_rewards[0]
        )


@pytest.mark.parametrize(
    ("headers", "body", "field"),
    [
        ({"content-type": "application/json"}, b'{"obs": [[1, 2]], "actions": [[0]]}', "obs"),
        ({"content-type": "application/json"}, b'{"obs": [[true]], "actions": [[0]]}', "obs"),
        ({"content-type": "application/json"}, b"\xff\xfe", "body"),
        ({"content-type": "text/plain"}, b"[]", "content-type"),
        ({"content-type": "application/x-recouple-float32"}, b"\0" * 8, "x-recouple-shape"),
    ],
)
def test_what_the_fast_path_cannot_answer_the_route_refuses(
    client: TestClient,
    app: FastAPI,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
    headers: dict[str, str],
    body: bytes,
    field: str,
) -> None:
    url = f"/api/v1/projects/{trained['pid']}/score"
    good_headers, good = bodies(rng)["float32"]
    assert client.post(
        url, content=good, headers={**auth(trained["key"]), **good_headers}
    ).is_success
    before = served(app)
    resp = client.post(url, content=body, headers={**auth(trained["key"]), **headers})
    assert resp.status_code == 422 and resp.json()["detail"].startswith(field + ":"), resp.text
    assert served(app) == before


def test_query_parameters_strangers_and_cookies_take_the_route(
    client: TestClient,
    app: FastAPI,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
) -> None:
    url, key, body = plain_request(trained, rng)
    assert client.post(url, content=body, headers=key).is_success
    before = served(app)
    with_reason = client.post(
        url, params={"rationale": "it gets closer"}, content=body, headers=key
    )
    assert with_reason.is_success and with_reason.json()["items"][0]["aligned"] is not None
    stranger = client.post(url, content=body, headers={**key, **auth("nope")})
    assert stranger.status_code == 401
    other = client.post(url.replace(trained["pid"], "0" * 32), content=body, headers=key)
    assert other.status_code == 404
    assert served(app) == before
    assert client.post(url, content=body, headers=key).is_success
    assert served(app) == before + 1


def test_off_by_setting_and_never_without_a_kept_grant(
    settings: Settings,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
) -> None:
    url, key, body = plain_request(trained, rng)
    off = build_app(settings.model_copy(update={"scoring_fast_path": False}))
    uncached = build_app(settings.model_copy(update={"scoring_cache_seconds": 0}))
    answers = []
    for other in (off, uncached):
        with TestClient(other) as c:
            answers += [c.post(url, content=body, headers=key).content for _ in range(2)]
    assert not hasattr(off.state, "scoring_fast_path")
    assert served(uncached) == 0
    assert len(set(answers)) == 1 and json.loads(answers[0])["items"]


def test_requests_waiting_for_the_scorer_thread_share_one_round(
    client: TestClient,
    app: FastAPI,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
) -> None:
    """Six plain requests queued while the scorer thread is busy are answered in one round
    (one forward pass), each with its own trajectory's numbers, as when scored alone."""
    url, key, _ = plain_request(trained, rng)
    payloads = [plain_request(trained, rng)[2] for _ in range(6)]
    alone = [client.post(url, content=body, headers=key) for body in payloads]  # route, then path
    fast_path = app.state.scoring_fast_path
    before, passes = served(app), fast_path.passes
    gate = threading.Event()
    fast_path.scorer.submit(gate.wait)  # the scorer thread is busy until the gate opens
    with ThreadPoolExecutor(len(payloads)) as pool:
        futures = [pool.submit(client.post, url, content=b, headers=key) for b in payloads]
        deadline = time.monotonic() + 30
        while fast_path.waiting < len(payloads) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fast_path.waiting == len(payloads)
        gate.set()
        together = [f.result() for f in futures]
    assert served(app) == before + len(payloads) and fast_path.passes == passes + 1
    for one, shared in zip(alone, together, strict=True):
        assert one.status_code == shared.status_code == 200, shared.text
        a, b = one.json()["items"][0], shared.json()["items"][0]
        np.testing.assert_allclose(b["step_rewards"], a["step_rewards"], rtol=1e-5, atol=1e-6)
        assert b["total"] == pytest.approx(a["total"], rel=1e-5, abs=1e-6)
    assert len({json.dumps(r.json()["items"][0]["step_rewards"]) for r in together}) == 6


def test_a_project_id_the_route_refuses_is_the_routes_to_answer(
    client: TestClient,
    app: FastAPI,
    trained: dict[str, Any],  # noqa: F811 - the fixture
    rng: np.random.Generator,
) -> None:
    """``uuid.UUID`` takes dashes anywhere among 32 hex digits; FastAPI's path parameter does
    not, and neither may the fast path."""
    url, headers, body = plain_request(trained, rng)
    assert client.post(url, content=body, headers=headers).status_code == 200  # fills the grant
    odd = trained["pid"].replace("-", "")
    odd = f"{odd[:4]}-{odd[4:]}"
    before = served(app)
    resp = client.post(url.replace(trained["pid"], odd), content=body, headers=headers)
    assert (resp.status_code, served(app)) == (422, before)
    assert "project_id" in resp.json()["detail"]
