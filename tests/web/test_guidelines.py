"""Guidelines (Markdown, rendered without running any HTML) on the first visit and behind "?"."""

from __future__ import annotations

import pytest

from tests.server.factories import auth
from tests.web.conftest import OpenPage, Studio

pytestmark = pytest.mark.browser
GUIDELINES = """# Push the puck
Prefer the arm that **reaches** the goal; see [the task](https://example.org/push).

- a collision is *always* worse
- <img src=x onerror="window.hacked = 1"> is just text
"""


def test_guidelines_show_on_the_first_visit_and_behind_the_question_mark(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    resp = studio.client.patch(
        f"/api/v1/projects/{lab.project_id}",
        json={"guidelines": GUIDELINES},
        headers=auth(studio.admin),
    )
    assert resp.status_code == 200
    page = open_page(lab)
    assert page.is_visible("#help")
    assert page.inner_text("#guidelines h3") == "Push the puck"
    assert page.inner_text("#guidelines strong") == "reaches"
    assert page.get_attribute("#guidelines a", "href") == "https://example.org/push"
    assert "<img src=x" in page.inner_text("#guidelines li:last-child")
    assert page.locator("#guidelines img").count() == 0
    assert page.evaluate("() => window.hacked") is None
    page.keyboard.press("Escape")
    assert page.is_hidden("#help")
    page.reload()
    page.wait_for_selector("#pair[data-query-id]")
    assert page.is_hidden("#help")  # seen once: not again until it changes
    page.keyboard.press("?")
    assert page.is_visible("#help") and page.inner_text(".keys").count("Enter") == 1


def test_a_click_on_a_video_zooms_it(studio: Studio, open_page: OpenPage) -> None:
    page = open_page(studio.labelling())
    before = page.locator("#video-left").bounding_box()
    page.click("#video-left")
    zoomed = page.locator("#video-left").bounding_box()
    assert before is not None and zoomed is not None
    assert zoomed["height"] > 1.3 * before["height"] and zoomed["width"] > 1.5 * before["width"]
    assert page.get_attribute("[data-zoom=left]", "aria-pressed") == "true"
    page.click("#video-left")
    assert page.locator("#video-left").bounding_box() == before
    page.click("#video-right")
    page.keyboard.press("Escape")
    assert page.get_attribute("[data-zoom=right]", "aria-pressed") == "false"
