"""The page fits the window, keeps a half-done answer over a reload, and passes axe-core."""

from __future__ import annotations

import pytest
from axe_playwright_python.sync_playwright import Axe
from playwright.sync_api import Page

from tests.web.conftest import OpenPage, Studio, wait_pair

pytestmark = pytest.mark.browser


def _inside(page: Page, selector: str, width: int, height: int) -> bool:
    box = page.locator(selector).bounding_box()
    assert box is not None, selector
    return bool(
        box["x"] >= 0
        and box["y"] >= 0
        and box["x"] + box["width"] <= width
        and box["y"] + box["height"] <= height
    )


@pytest.mark.parametrize(("width", "height"), [(1280, 720), (800, 600)])
def test_the_choices_fit_the_window(
    studio: Studio, open_page: OpenPage, width: int, height: int
) -> None:
    page = open_page(studio.labelling(), width=width, height=height)
    page.keyboard.press("ArrowLeft")  # choosing moves the focus to the reason box
    for choice in ("left", "equal", "both_bad", "skip", "right"):
        assert _inside(page, f"[data-choice={choice}]", width, height), choice
    for selector in ("#rationale", "#submit", "#task-text", "#progress", "#video-left"):
        assert _inside(page, selector, width, height), selector
    assert page.evaluate("() => window.scrollY") == 0
    video = page.locator("#video-left").bounding_box()
    assert video is not None and video["height"] >= 0.3 * height


def test_a_reload_keeps_the_chosen_side_and_the_typed_reason(
    studio: Studio, open_page: OpenPage
) -> None:
    page = open_page(studio.labelling())
    shown = wait_pair(page)
    page.keyboard.press("ArrowRight")
    page.keyboard.type("half a reas")
    page.reload()
    assert wait_pair(page) == shown
    assert page.get_attribute("[data-choice=right]", "aria-pressed") == "true"
    assert page.input_value("#rationale") == "half a reas"


def test_names_roles_and_no_serious_axe_violations(studio: Studio, open_page: OpenPage) -> None:
    page = open_page(studio.labelling())
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Escape")
    assert page.get_attribute("[data-choice=left]", "aria-pressed") == "true"
    assert page.get_attribute("[data-choice=right]", "aria-pressed") == "false"
    names = ("Left segment", "Right segment", "Reason", "One frame back (,)", "Pause (Space)")
    for name in names:
        assert page.get_by_label(name, exact=True).count() == 1, name
    results = Axe().run(page)
    serious = [
        (v["id"], [n["target"] for n in v["nodes"]])
        for v in results.response["violations"]
        if v["impact"] in ("serious", "critical")
    ]
    assert serious == []
