"""Example pairs in the guidelines, changing any answer still revisable (H), stale drafts
cleaned, and uploaded frames shown at the project's render size: keyboard first, in Chromium."""

from __future__ import annotations

import itertools
import json
import time
import uuid
from typing import Any

import pytest
from axe_playwright_python.sync_playwright import Axe
from playwright.sync_api import Page

from server.db.base import utcnow
from server.db.models import Annotation, AnnotationRevision, Choice
from tests.server.factories import auth, make_pairs, next_query
from tests.web.conftest import OpenPage, Studio, label, query_id, wait_pair, wait_saved, wait_text

pytestmark = pytest.mark.browser


def _put_examples(studio: Studio, project_id: str, items: list[dict[str, Any]]) -> None:
    resp = studio.client.put(
        f"/api/v1/projects/{project_id}/examples", json={"items": items}, headers=auth(studio.admin)
    )
    assert resp.status_code == 200, resp.text


def _example_times(page: Page) -> list[list[float]]:
    """[currentTime, start, end, paused] of each example video."""
    return page.evaluate(
        """() => [...document.querySelectorAll('#examples video')].map((v) =>
             [v.currentTime, Number(v.dataset.start), Number(v.dataset.end), v.paused ? 1 : 0])"""
    )


def _serious_axe(page: Page) -> list[Any]:
    results = Axe().run(page)
    return [
        (v["id"], [n["target"] for n in v["nodes"]])
        for v in results.response["violations"]
        if v["impact"] in ("serious", "critical")
    ]


def test_example_pairs_loop_in_the_guidelines_with_their_answer_and_reason(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling(n_pairs=3)
    example = make_pairs(studio.client, studio.admin, lab.project_id, 1)[0]["id"]
    reason = "the red square gets further along"
    _put_examples(
        studio, lab.project_id, [{"query_id": example, "answer": "b", "rationale": reason}]
    )
    page = open_page(lab)
    assert page.is_visible("#help")  # examples alone open the help on the first visit
    assert page.locator("#examples figure").count() == 1
    caption = page.inner_text("#examples figcaption")
    assert caption == f"Right is better: {reason}"
    assert page.get_by_label("Example 1, left", exact=True).count() == 1
    page.wait_for_function(
        """() => [...document.querySelectorAll('#examples video')]
                   .every((v) => !v.paused && v.readyState >= 2)""",
        timeout=15_000,
    )
    samples = []
    for _ in range(30):  # the 20-step window lasts 1 s at 20 fps: three loops or so
        samples.append(_example_times(page))
        page.wait_for_timeout(100)
    lefts = [s[0] for s in samples]
    for now, start, end, paused in [v for s in samples for v in s]:
        assert start - 0.05 <= now <= end + 0.1 and not paused, (now, start, end)
    assert any(b[0] < a[0] for a, b in itertools.pairwise(lefts))  # it looped
    # In step: the two sides' offsets into their windows agree, modulo the window (a sample
    # can land as one side has looped and the other is about to).
    (now_l, start_l, end_l, _), (now_r, start_r, _, _) = samples[-1]
    apart = abs((now_l - start_l) - (now_r - start_r)) % (end_l - start_l)
    assert min(apart, end_l - start_l - apart) < 0.2, samples[-1]
    assert _serious_axe(page) == []
    page.keyboard.press("Escape")
    assert page.is_hidden("#help")
    page.wait_for_function(  # closed: they stop
        "() => [...document.querySelectorAll('#examples video')].every((v) => v.paused)"
    )
    page.keyboard.press("?")
    page.wait_for_function(
        "() => [...document.querySelectorAll('#examples video')].every((v) => !v.paused)"
    )
    page.keyboard.press("Escape")
    seen = {label(page, "ArrowLeft", "ok") for _ in range(2)} | {query_id(page)}
    assert example not in seen  # an example is not served as a question


def _answer(studio: Studio, query: str) -> tuple[Choice | None, str, int]:
    with studio.app.state.sessionmaker() as session:
        row = session.query(Annotation).filter(Annotation.query_id == uuid.UUID(query)).one()
        revisions = session.query(AnnotationRevision).filter_by(annotation_id=row.id).count()
        return row.choice, row.rationale, revisions


def _focus_entry(page: Page, query: str) -> None:
    """Move through the recent answers with ↓ until the one for ``query`` has the focus."""
    for _ in range(10):
        if page.evaluate("() => document.activeElement.dataset.queryId") == query:
            return
        page.keyboard.press("ArrowDown")
    raise AssertionError(f"no entry for {query}")


def test_h_reopens_any_answer_whose_lease_lasts_and_a_late_change_is_refused(
    studio: Studio, open_page: OpenPage
) -> None:
    page = open_page(studio.labelling(n_pairs=6))
    answered = [query_id(page)]
    for key, reason in [("ArrowLeft", "closer"), ("ArrowRight", "further")]:
        label(page, key, reason)
        answered.append(query_id(page))
    label(page, "ArrowDown", "same")
    on_screen = query_id(page)
    wait_saved(page, 3)
    first, second, third = answered
    # H in the reason box types a letter: no shortcut fires while a control has the focus.
    page.focus("#rationale")
    page.keyboard.press("h")
    assert page.is_hidden("#recent") and page.input_value("#rationale") == "h"
    page.keyboard.press("Backspace")
    page.keyboard.press("Escape")
    page.keyboard.press("h")
    page.wait_for_selector("#recent[open]")
    assert page.locator("#recent-list button").count() == 3
    assert "last answer" in page.inner_text("#recent-list li:first-child")
    _focus_entry(page, first)
    page.keyboard.press("Enter")
    wait_pair(page, after=on_screen)
    assert query_id(page) == first and page.is_hidden("#recent")
    assert page.get_attribute("[data-choice=left]", "aria-pressed") == "true"
    assert page.input_value("#rationale") == "closer"
    assert "Changing an earlier answer" in page.inner_text("#message")
    page.keyboard.press("ArrowRight")  # the reason box gets the focus
    page.keyboard.press("Control+a")
    page.keyboard.type("actually further")
    page.keyboard.press("Enter")
    wait_pair(page, after=first)
    assert query_id(page) == on_screen  # back to the pair that was on screen
    wait_text(page, "toast", "Changed: Right, 'actually further'")
    assert _answer(studio, first) == (Choice.RIGHT, "actually further", 1)
    # The second answer's lease ends while the list is open: the server refuses the change.
    page.keyboard.press("h")
    page.wait_for_selector("#recent[open]")
    _focus_entry(page, second)
    with studio.app.state.sessionmaker.begin() as session:
        row = session.query(Annotation).filter(Annotation.query_id == uuid.UUID(second)).one()
        row.lease_until = utcnow()
    page.keyboard.press("Enter")
    wait_pair(page, after=on_screen)
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Enter")
    wait_pair(page, after=second)
    wait_text(page, "message", "Not changed: the time to change that answer has ended")
    assert _answer(studio, second) == (Choice.RIGHT, "further", 0)
    assert _answer(studio, third)[:2] == (Choice.EQUAL, "same")
    page.keyboard.press("h")  # the list no longer offers it
    page.wait_for_selector("#recent[open]")
    offered = page.eval_on_selector_all(
        "#recent-list button", "bs => bs.map(b => b.dataset.queryId)"
    )
    assert second not in offered and first in offered
    assert _serious_axe(page) == []


def test_stale_drafts_are_removed_on_load_and_the_outbox_is_delivered(
    studio: Studio, open_page: OpenPage
) -> None:
    lab = studio.labelling(n_pairs=5)
    page = open_page(lab)
    shown = query_id(page)
    page.keyboard.press("ArrowRight")
    page.keyboard.type("half typed")
    page.keyboard.press("Escape")
    assert json.loads(page.evaluate(f"() => localStorage.getItem('recouple.draft.{shown}')"))[
        "leaseUntil"
    ]
    studio.answer(lab.token, shown)  # answered in another tab
    waiting = next_query(studio.client, lab.token, lab.project_id, exclude=[shown])["query"]
    me = studio.client.get("/api/v1/auth/me", headers=auth(lab.token)).json()
    now_ms = time.time() * 1000
    day = 24 * 3600 * 1000
    soon, gone = utcnow().isoformat(), "2020-01-01T00:00:00+00:00"
    kept, expired, old, broken = (str(uuid.uuid4()) for _ in range(4))
    future = "2999-01-01T00:00:00+00:00"
    store = {
        f"recouple.draft.{expired}": json.dumps(
            {"choice": "left", "savedAt": now_ms, "leaseUntil": gone}
        ),
        f"recouple.draft.{old}": json.dumps(
            {"choice": "left", "savedAt": now_ms - 2 * day, "leaseUntil": future}
        ),
        f"recouple.draft.{broken}": "{not json",
        f"recouple.draft.{kept}": json.dumps(
            {"choice": "left", "savedAt": now_ms, "leaseUntil": future}
        ),
        f"recouple.draft.{waiting['query_id']}": json.dumps({"choice": "left", "leaseUntil": soon}),
        f"recouple.outbox.{me['id']}": json.dumps(
            [
                {
                    "queryId": waiting["query_id"],
                    "body": {
                        "choice": "left",
                        "rationale": "from the outbox",
                        "idempotency_key": "k-1",
                    },
                    "revise": False,
                    "label": "Left, 'from the outbox'",
                }
            ]
        ),
    }
    page.evaluate(
        "(store) => Object.entries(store).forEach(([k, v]) => localStorage.setItem(k, v))", store
    )
    page.reload()
    wait_pair(page)
    page.wait_for_function(
        f"() => localStorage.getItem('recouple.draft.{shown}') === null", timeout=15_000
    )
    left = page.evaluate(
        "() => Object.keys(localStorage).filter((k) => k.startsWith('recouple.draft.'))"
    )
    assert left == [f"recouple.draft.{kept}"]
    page.wait_for_function(
        f"() => localStorage.getItem('recouple.outbox.{me['id']}') === '[]'", timeout=15_000
    )
    assert _answer(studio, waiting["query_id"]) == (Choice.LEFT, "from the outbox", 0)
    assert query_id(page) not in (shown, waiting["query_id"])


def test_uploaded_frames_play_at_the_render_size_with_crisp_edges(
    studio: Studio, open_page: OpenPage
) -> None:
    for render_size in (256, 128):
        page = open_page(studio.labelling(render_size=render_size))
        page.wait_for_function("() => document.getElementById('video-left').readyState >= 2")
        size = page.evaluate(
            "() => { const v = document.getElementById('video-left');"
            " return [v.videoWidth, v.videoHeight]; }"
        )
        assert size == [render_size, render_size]  # 64-px uploads, enlarged 4x or 2x
        # Across the square's edges, at the video's own resolution: the green channel goes
        # from the floor's 200 to the square's 40-160 within a pixel or two, not a smear.
        widths = page.evaluate(
            """() => { const v = document.getElementById('video-left');
                 const c = Object.assign(document.createElement('canvas'),
                                         {width: v.videoWidth, height: v.videoHeight});
                 const g = c.getContext('2d'); g.drawImage(v, 0, 0);
                 const d = g.getImageData(0, 0, c.width, c.height).data;
                 const out = [];
                 for (let y = 0; y < c.height; y += 1) {
                   let blur = 0, edge = false;
                   for (let x = 0; x < c.width; x += 1) {
                     const green = d[4 * (y * c.width + x) + 1];
                     if (green < 170) edge = true;
                     if (green > 175 && green < 190 && edge) blur += 1;
                   }
                   if (edge) out.push(blur);
                 }
                 return out; }"""
        )
        assert widths and max(widths) <= 4, widths
