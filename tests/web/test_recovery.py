"""Outages and conflicts: the page retries, says so, keeps answers and moves on."""

from __future__ import annotations

import pytest
from playwright.sync_api import Page, Route

from tests.web.conftest import OpenPage, Studio, label, query_id, wait_pair, wait_text

pytestmark = pytest.mark.browser
API = "**/api/v1/**"


def _down(route: Route) -> None:
    route.abort("connectionrefused")


def _failing(route: Route) -> None:
    route.fulfill(status=500, body="Internal Server Error")


def _status(page: Page) -> str:
    return page.inner_text("#status")


def test_the_empty_queue_keeps_polling_through_errors(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling(n_pairs=0)
    page = open_page(lab, pair=False)
    assert "All done" in page.inner_text("#empty")
    page.route(API, _down)
    page.wait_for_timeout(6_500)  # the 5 s poll fails, and its retries too
    wait_text(page, "status", "Can't reach the server")
    page.unroute(API, _down)
    studio.add_pairs(lab.project_id, 2)
    page.wait_for_selector("#pair[data-query-id]:not([hidden])", timeout=25_000)
    assert _status(page) == ""


def test_a_reload_while_the_api_is_down_does_not_ask_to_sign_in(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    shown = query_id(page)
    page.route(API, _down)
    page.reload()
    wait_text(page, "status", "Can't reach the server")
    assert page.is_hidden("#signin")
    page.unroute(API, _down)
    assert wait_pair(page) == shown


def test_a_pair_answered_in_another_tab_is_a_message_and_the_page_moves_on(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    shown = query_id(page)
    studio.answer(lab.token, shown, "left")
    label(page, "ArrowRight", "mine")
    wait_text(page, "message", "already been answered")
    assert "query_id" not in page.inner_text("#message")
    [row] = studio.export(lab.project_id)
    assert row["query_id"] == shown and row["choice"] == "left"


def test_answers_wait_out_an_outage_across_a_reload(studio: Studio, open_page: OpenPage) -> None:
    lab = studio.labelling()
    page = open_page(lab)
    first = query_id(page)
    page.route("**/annotation", _failing)
    second = label(page, "ArrowRight", "kept through the outage")
    wait_text(page, "status", "Not saved yet (1 answer waiting)")
    assert "retrying" in _status(page) and "Internal Server Error" not in _status(page)
    page.reload()
    assert wait_pair(page) == second  # the unsent answer's pair is not served again
    wait_text(page, "status", "Not saved yet (1 answer waiting)")
    assert studio.export(lab.project_id) == []
    page.unroute("**/annotation", _failing)
    page.wait_for_function(
        "() => document.getElementById('status').textContent === ''", timeout=40_000
    )
    [row] = studio.export(lab.project_id)
    assert row["query_id"] == first and row["rationale"] == "kept through the outage"


def test_an_undo_on_the_finished_screen_leaves_one_poll_running(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling(n_pairs=1)
    page = open_page(lab)
    page.keyboard.press("ArrowLeft")
    page.keyboard.type("closer")
    page.keyboard.press("Enter")
    wait_text(page, "toast", "U to undo")
    page.wait_for_selector("#empty:not([hidden])")
    page.keyboard.press("u")  # back to the pair, changed, and back to the finished screen
    wait_pair(page)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Enter")
    wait_text(page, "toast", "Changed")
    page.wait_for_selector("#empty:not([hidden])")
    polls: list[str] = []
    page.on("request", lambda r: polls.append(r.url) if r.url.endswith("/queries/next") else None)
    page.wait_for_timeout(11_000)  # two 5 s poll periods
    assert 1 <= len(polls) <= 3, polls  # one loop; two (or more) loops would ask 4+ times
