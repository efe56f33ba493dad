"""Keyboard-first labelling: shortcuts, focus, controls keeping their own keys, undo, chips."""

from __future__ import annotations

import pytest
from playwright.sync_api import Page

from tests.web.conftest import OpenPage, Studio, label, query_id, wait_pair, wait_text

pytestmark = pytest.mark.browser


def _pressed(page: Page) -> list[str]:
    return page.eval_on_selector_all(
        "[data-choice][aria-pressed=true]", "els => els.map(e => e.dataset.choice)"
    )


def _active(page: Page) -> str:
    return str(page.evaluate("() => document.activeElement.id || document.activeElement.tagName"))


def _by_query(studio: Studio, project_id: str) -> dict[str, dict[str, object]]:
    return {row["query_id"]: row for row in studio.export(project_id)}


def test_focus_leaves_the_reason_box_after_submit(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    label(page, "ArrowRight", "first")
    assert _active(page) != "rationale"
    page.keyboard.press("ArrowLeft")  # on the second pair: a choice, not a cursor move
    assert _pressed(page) == ["left"]
    assert _active(page) == "rationale"


def test_a_late_dialog_close_leaves_the_reason_being_typed(
    studio: Studio, open_page: OpenPage
) -> None:
    """A dialog's "close" event comes a task after Escape: an annotator who chose and began
    the reason meanwhile keeps the focus and every letter (it once moved to the page)."""
    lab = studio.labelling()
    page = open_page(lab)
    # Chromium sometimes delivers the keys typed right after Escape while the focus is still on
    # the closed dialog's button (it once cost the ←): ten tries make that case near certain.
    for _ in range(10):
        page.keyboard.press("?")
        page.keyboard.press("Escape")
        page.keyboard.press("ArrowLeft")
        page.keyboard.type("ab")
        assert page.get_attribute('[data-choice="left"]', "aria-pressed") == "true"
        assert page.input_value("#rationale") == "ab"
        page.fill("#rationale", "")
        page.keyboard.press("Escape")  # back to the page's keys
    page.keyboard.press("?")
    page.keyboard.press("Escape")
    page.keyboard.press("ArrowLeft")
    page.keyboard.type("ab")
    for dialog in ("help", "recent"):  # as if each dialog's close event came only now
        page.evaluate(
            f"() => document.getElementById('{dialog}').dispatchEvent(new Event('close'))"
        )
    page.keyboard.type("c")
    assert _active(page) == "rationale"
    assert page.input_value("#rationale") == "abc"


def test_arrow_keys_on_the_scrubber_step_frames_and_choose_nothing(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    shown = query_id(page)
    page.click("#scrubber")
    page.wait_for_function("() => document.getElementById('video-left').paused")
    before = int(page.input_value("#scrubber"))
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"() => document.getElementById('scrubber').value === '{before + 1}'")
    assert _pressed(page) == []
    page.keyboard.press("Escape")
    page.keyboard.press("Enter")
    assert "Choose first" in page.inner_text("#message")
    assert query_id(page) == shown
    assert studio.export(lab.project_id) == []


def test_focused_buttons_and_controls_get_their_own_keys(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    shown = query_id(page)
    page.focus("[data-choice=equal]")
    page.keyboard.press("Enter")  # presses the focused button: chooses, does not submit
    assert _pressed(page) == ["equal"] and query_id(page) == shown
    page.keyboard.press("Escape")
    page.keyboard.press(" ")  # on the page: pause
    page.wait_for_function("() => document.getElementById('video-left').paused")
    page.focus("#loop")
    page.keyboard.press(" ")  # on the checkbox: unticks it, and does not play
    assert page.is_checked("#loop") is False
    page.wait_for_timeout(300)
    assert page.evaluate("() => document.getElementById('video-left').paused")
    page.focus("#sign-out")
    page.keyboard.press("Enter")
    page.wait_for_selector("#signin:not([hidden])", timeout=15_000)
    assert studio.export(lab.project_id) == []


def test_an_empty_reason_is_nudged_once(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    shown = query_id(page)
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Enter")
    assert "No reason given" in page.inner_text("#message")
    assert query_id(page) == shown
    page.keyboard.press("Enter")
    wait_pair(page, after=shown)
    wait_text(page, "toast", "Saved: Left (U to undo)")
    [row] = studio.export(lab.project_id)
    assert row["choice"] == "left" and row["rationale"] == ""


def test_ten_pairs_by_keyboard_with_chips_undo_skip_and_both_bad(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling(n_pairs=12)
    page = open_page(lab)
    ids = [query_id(page)]
    ids.append(label(page, "ArrowLeft", "avoids the wall"))
    ids.append(label(page, "ArrowRight", "avoids the wall"))
    ids.append(label(page, "ArrowRight", "faster to the goal"))
    page.wait_for_selector("[data-chip='2']")
    assert page.inner_text("[data-chip='1']").endswith("avoids the wall")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("1")  # in the empty reason box: the most used reason
    assert page.input_value("#rationale") == "avoids the wall"
    page.keyboard.press("Enter")
    ids.append(wait_pair(page, after=ids[-1]))
    wait_text(page, "toast", "U to undo")
    page.keyboard.press("u")  # back to the pair just answered, with its answer
    wait_pair(page, after=ids[-1])
    assert query_id(page) == ids[3] and _pressed(page) == ["left"]
    assert page.input_value("#rationale") == "avoids the wall"
    page.keyboard.press("ArrowDown")
    page.fill("#rationale", "the same to me")
    page.keyboard.press("Enter")
    assert wait_pair(page, after=ids[3]) == ids[4]  # back to where we were
    wait_text(page, "toast", "Changed: Equal")
    ids.append(label(page, "s", ""))
    ids.append(label(page, "b", "both hit the wall"))
    for reason in ("close call", "smoother", "straighter path", "slower"):
        ids.append(label(page, "ArrowRight", reason))
    wait_text(page, "progress", "10 / 12 labelled · 2 open")  # all ten acknowledged
    rows = _by_query(studio, lab.project_id)
    assert len(rows) == 10
    assert rows[ids[3]]["choice"] == "equal" and rows[ids[3]]["rationale"] == "the same to me"
    [earlier] = rows[ids[3]]["revisions"]  # type: ignore[misc]
    assert earlier["choice"] == "left" and earlier["rationale"] == "avoids the wall"
    assert rows[ids[4]]["choice"] == "skip" and rows[ids[5]]["choice"] == "both_bad"
    assert [rows[i]["rationale"] for i in ids[6:10]] == [
        "close call",
        "smoother",
        "straighter path",
        "slower",
    ]
