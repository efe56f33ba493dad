"""The reason box's suggestions: prefix first, none for an empty box, stale replies dropped."""

from __future__ import annotations

import pytest
from playwright.sync_api import Page

from tests.web.conftest import OpenPage, Studio

pytestmark = pytest.mark.browser
REASONS = ["avoids the wall", "aims at the goal", "avid pusher", "slow but avoids it"]
# The reply for the prefix "av" is held back 1.5 s, so it arrives after the one for "avo".
SLOW_AV = """
const fetch0 = window.fetch;
window.fetch = async (url, init) => {
  const resp = await fetch0(url, init);
  if (String(url).includes('prefix=av&')) await new Promise(r => setTimeout(r, 1500));
  return resp;
};
"""


def _items(page: Page) -> list[str]:
    return page.eval_on_selector_all("#suggestions li", "els => els.map(e => e.textContent)")


def _typing_page(studio: Studio, open_page: OpenPage) -> Page:
    lab = studio.labelling(n_pairs=6)
    studio.seed_reasons(lab.project_id, REASONS)
    page = open_page(lab)
    page.keyboard.press("ArrowLeft")
    return page


def test_an_empty_box_lists_nothing(studio: Studio, open_page: OpenPage) -> None:
    page = _typing_page(studio, open_page)
    page.wait_for_timeout(600)
    assert page.is_hidden("#suggestions") and _items(page) == []
    assert page.get_attribute("#rationale", "aria-expanded") == "false"


def test_prefix_matches_first_and_a_stale_reply_is_ignored(
    studio: Studio, open_page: OpenPage
) -> None:
    page = _typing_page(studio, open_page)
    page.evaluate(SLOW_AV)
    page.keyboard.type("av")
    page.wait_for_timeout(300)  # the request for "av" has left
    page.keyboard.type("o")
    page.wait_for_selector("#suggestions li")
    page.wait_for_timeout(1_800)  # the slow "av" reply has come and gone
    assert _items(page) == ["avoids the wall", "slow but avoids it"]
    assert page.get_attribute("#rationale", "role") == "combobox"
    assert page.get_attribute("#suggestions", "role") == "listbox"
    assert page.get_attribute("#rationale", "aria-expanded") == "true"


def test_down_pressed_before_the_reply_picks_the_first(studio: Studio, open_page: OpenPage) -> None:
    page = _typing_page(studio, open_page)
    page.keyboard.type("ai")
    page.keyboard.press("ArrowDown")  # before the 120 ms debounce and the reply
    page.wait_for_selector("#suggestions li[aria-selected=true]")
    assert page.inner_text("#suggestions li[aria-selected=true]") == "aims at the goal"
    page.keyboard.press("Tab")
    assert page.input_value("#rationale") == "aims at the goal"
