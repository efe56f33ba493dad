"""The annotator's page in real Chromium (Debian's), driven by Playwright: one labelling round."""

from __future__ import annotations

import os
import uuid

import pytest
from playwright.sync_api import Page

from server.db.models import Annotation, Choice, PresentedOrder, Query, Segment
from tests.web.conftest import OpenPage, Studio, wait_pair

pytestmark = pytest.mark.browser


def _wait_playing(page: Page) -> None:
    """Both videos playing, at the default render size (the 64-px uploads enlarged 4x)."""
    page.wait_for_function(
        """() => [...document.querySelectorAll('#videos video')].every(v =>
             v.readyState >= 2 && v.videoWidth === 256 && !v.paused)""",
        timeout=15_000,
    )


def test_label_a_pair_in_chromium(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    page.context.clear_cookies()
    page.goto(f"{studio.base}/web/")
    page.fill("#token", lab.token)
    page.click("#signin-form button[type=submit]")
    first = wait_pair(page)
    assert page.inner_text("#task-text") == "push the puck to the goal"
    assert "token" not in page.url
    _wait_playing(page)
    assert page.inner_text("#progress") == "0 / 4 labelled · 4 open"
    left_src = page.get_attribute("#video-left", "src")
    page.keyboard.press("ArrowRight")
    assert page.evaluate("() => document.activeElement.id") == "rationale"
    page.keyboard.type("smoother and faster")
    if shot := os.environ.get("RECOUPLE_SCREENSHOT"):
        page.screenshot(path=shot)
    page.keyboard.press("Enter")
    wait_pair(page, after=first)
    _wait_playing(page)
    # The count leaves out the pair just answered, and the preloaded one stays open once.
    page.wait_for_function(
        "() => document.getElementById('progress').textContent === '1 / 4 labelled · 3 open'"
    )
    assert left_src is not None
    with studio.app.state.sessionmaker() as session:
        answer = session.query(Annotation).filter(Annotation.query_id == uuid.UUID(first)).one()
        query = session.get_one(Query, answer.query_id)
        seg_a = session.get_one(Segment, query.segment_a_id)
    assert answer.choice is Choice.RIGHT and answer.rationale == "smoother and faster"
    a_was_left = str(seg_a.trajectory_id) in left_src
    assert answer.presented_order is (PresentedOrder.AB if a_was_left else PresentedOrder.BA)
