"""The scrubber seeks, and the recorded replays and time on screen are the annotator's own."""

from __future__ import annotations

from datetime import datetime

import pytest
from playwright.sync_api import Page

from tests.web.conftest import SEGMENT, OpenPage, Studio, label, query_id, wait_saved

pytestmark = pytest.mark.browser
HIDE = """(hidden) => {
  Object.defineProperty(document, 'hidden', { configurable: true, get: () => hidden });
  document.dispatchEvent(new Event('visibilitychange'));
}"""


def _frame(page: Page) -> int:
    return int(page.input_value("#scrubber"))


def _click_scrubber_at(page: Page, fraction: float) -> None:
    box = page.locator("#scrubber").bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)


def test_the_scrubber_seeks_and_stays(studio: Studio, open_page: OpenPage) -> None:
    page = open_page(studio.labelling())
    _click_scrubber_at(page, 0.8)
    page.wait_for_timeout(700)
    frame = _frame(page)
    assert frame >= 0.6 * SEGMENT
    assert page.evaluate("() => document.getElementById('video-left').paused")
    assert page.inner_text("#frame-label") == f"{frame + 1} / {SEGMENT}"
    _click_scrubber_at(page, 0.1)
    page.wait_for_timeout(500)
    assert _frame(page) <= 0.3 * SEGMENT


def _rows(studio: Studio, project_id: str) -> dict[str, dict[str, object]]:
    return {r["query_id"]: r for r in studio.export(project_id)}


def test_replays_count_the_annotators_own_and_not_the_loop(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    first = query_id(page)
    page.wait_for_timeout(2_600)  # the 1 s segment loops about twice by itself
    second = label(page, "ArrowLeft", "looped")
    page.keyboard.press("r")
    page.keyboard.press("r")
    _click_scrubber_at(page, 0.5)
    page.keyboard.press("Escape")
    label(page, "ArrowLeft", "replayed")
    wait_saved(page, 2)
    rows = _rows(studio, lab.project_id)
    assert rows[first]["replays"] == 0
    assert rows[second]["replays"] == 3


def test_time_with_the_tab_hidden_is_left_out(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    first = query_id(page)
    page.evaluate(HIDE, True)
    page.wait_for_timeout(3_000)
    page.evaluate(HIDE, False)
    label(page, "ArrowLeft", "after a break")
    wait_saved(page, 1)
    row = _rows(studio, lab.project_id)[first]
    shown = datetime.fromisoformat(str(row["shown_at"]))
    answered = datetime.fromisoformat(str(row["answered_at"]))
    assert (answered - shown).total_seconds() < 2.5
