"""The annotator's page in real Chromium (Debian's), driven by Playwright."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient
from playwright.sync_api import Page, sync_playwright

from server.config import Settings
from server.db.models import Annotation, Choice, PresentedOrder, Query, Segment
from tests.server.conftest import alembic_config, build_app
from tests.server.factories import (
    admin_token,
    create_annotator_token,
    create_project,
    make_pairs,
    upload,
)
from tests.server.live import serve

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
STEPS, SEGMENT = 40, 20


def moving_square(
    steps: int, size: int, colour: tuple[int, int, int], rng: np.random.Generator
) -> list:
    """Frames of a square sliding across a grey floor (something visible in a screenshot)."""
    frames = np.full((steps, size, size, 3), 200, dtype=np.uint8)
    y = int(rng.integers(8, size - 24))
    for t in range(steps):
        x = int(t * (size - 16) / steps)
        frames[t, y : y + 16, x : x + 16] = colour
    return frames.tolist()


@pytest.fixture
def page_app(tmp_path: Path) -> Iterator[tuple[FastAPI, TestClient]]:
    url = f"sqlite:///{tmp_path / 'web.db'}"
    command.upgrade(alembic_config(url), "head")
    app = build_app(Settings(database_url=url, data_dir=tmp_path / "data", seed=0))
    with TestClient(app) as client:
        yield app, client


def _setup(app: FastAPI, client: TestClient) -> str:
    admin = admin_token(app)
    project = create_project(client, admin, segment_length=SEGMENT)
    rng = np.random.default_rng(0)
    colours = [(200, 40, 40), (40, 90, 220), (30, 160, 60)]
    trajs = [
        {
            "obs": rng.normal(size=(STEPS, 4)).tolist(),
            "actions": rng.normal(size=(STEPS, 2)).tolist(),
            "frames": moving_square(STEPS, 64, c, rng),
        }
        for c in colours
    ]
    upload(client, admin, project["id"], trajs)
    make_pairs(client, admin, project["id"], 4)
    return create_annotator_token(client, admin, project["id"], name="browser")


def _wait_playing(page: Page) -> None:
    page.wait_for_function(
        """() => [...document.querySelectorAll('video')].every(v =>
             v.readyState >= 2 && v.videoWidth === 64)""",
        timeout=15_000,
    )
    start = page.evaluate("() => document.getElementById('video-left').currentTime")
    page.wait_for_function(
        f"""() => {{ const l = document.getElementById('video-left');
                    const r = document.getElementById('video-right');
                    return !l.paused && !r.paused && l.currentTime > {start} + 0.1; }}""",
        timeout=15_000,
    )


def _check_token_link(page: Page, base: str, token: str) -> None:
    """A fresh browser (no cookie) signed in by the printed link's fragment."""
    page.goto(f"{base}/web/#token={token}")
    page.wait_for_selector("#pair[data-query-id]", timeout=15_000)
    assert "token" not in page.url


def test_label_a_pair_in_chromium(page_app: tuple[FastAPI, TestClient], tmp_path: Path) -> None:
    app, client = page_app
    token = _setup(app, client)
    with serve(app) as base, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{base}/web/")
        page.fill("#token", token)
        page.click("#signin-form button[type=submit]")
        page.wait_for_selector("#pair[data-query-id]", timeout=15_000)
        assert page.inner_text("#task-text") == "push the puck to the goal"
        _wait_playing(page)
        first = page.get_attribute("#pair", "data-query-id")
        left_src = page.get_attribute("#video-left", "src")
        page.keyboard.press("ArrowRight")
        assert page.evaluate("() => document.activeElement.id") == "rationale"
        page.keyboard.type("smoother and faster")
        if shot := os.environ.get("RECOUPLE_SCREENSHOT"):
            page.screenshot(path=shot)
        page.keyboard.press("Enter")
        page.wait_for_function(
            f"() => document.getElementById('pair').dataset.queryId !== '{first}'", timeout=15_000
        )
        _wait_playing(page)
        assert "1 / 4 labelled · 3 open" in page.inner_text("#progress")
        _check_token_link(browser.new_context().new_page(), base, token)
        browser.close()
    assert errors == []
    assert first is not None and left_src is not None
    with app.state.sessionmaker() as session:
        answer = session.query(Annotation).filter(Annotation.query_id == uuid.UUID(first)).one()
        query = session.get_one(Query, answer.query_id)
        seg_a = session.get_one(Segment, query.segment_a_id)
    assert answer.choice is Choice.RIGHT and answer.rationale == "smoother and faster"
    a_was_left = str(seg_a.trajectory_id) in left_src
    assert answer.presented_order is (PresentedOrder.AB if a_was_left else PresentedOrder.BA)
