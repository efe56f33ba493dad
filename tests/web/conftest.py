"""One live server and one Debian Chromium for the page tests; each test gets its own project."""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient
from playwright.sync_api import Browser, BrowserContext, Page, sync_playwright

from server.config import Settings
from tests.server.conftest import alembic_config, build_app
from tests.server.factories import (
    admin_token,
    auth,
    create_annotator_token,
    create_project,
    make_pairs,
    next_query,
    upload,
)
from tests.server.live import serve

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
STEPS, SEGMENT, SIZE = 40, 20, 64
COLOURS = [(200, 40, 40), (40, 90, 220), (30, 160, 60)]


def moving_square(
    steps: int, size: int, colour: tuple[int, int, int], rng: np.random.Generator
) -> list[Any]:
    """Frames of a square sliding across a grey floor (something visible in a screenshot)."""
    frames = np.full((steps, size, size, 3), 200, dtype=np.uint8)
    y = int(rng.integers(8, size - 24))
    for t in range(steps):
        x = int(t * (size - 16) / steps)
        frames[t, y : y + 16, x : x + 16] = colour
    return frames.tolist()


@dataclass(frozen=True)
class Labelling:
    """A project with pairs and one annotator, ready for the page."""

    project_id: str
    token: str


@dataclass
class Studio:
    """The app served on loopback, with an admin to set projects up."""

    app: FastAPI
    client: TestClient
    base: str
    admin: str

    def labelling(self, n_pairs: int = 4, **project: Any) -> Labelling:
        """A fresh project with ``n_pairs`` pairs of 20-step segments and an annotator."""
        created = create_project(self.client, self.admin, segment_length=SEGMENT, **project)
        rng = np.random.default_rng(0)
        trajs = [
            {
                "obs": rng.normal(size=(STEPS, 4)).tolist(),
                "actions": rng.normal(size=(STEPS, 2)).tolist(),
                "frames": moving_square(STEPS, SIZE, c, rng),
            }
            for c in COLOURS
        ]
        upload(self.client, self.admin, created["id"], trajs)
        if n_pairs:
            make_pairs(self.client, self.admin, created["id"], n_pairs)
        token = create_annotator_token(self.client, self.admin, created["id"], name="browser")
        return Labelling(created["id"], token)

    def add_pairs(self, project_id: str, n_pairs: int) -> None:
        """More pairs in the project."""
        make_pairs(self.client, self.admin, project_id, n_pairs)

    def answer(self, token: str, query_id: str, choice: str = "left") -> None:
        """Answer a query through the API (as another tab of the same annotator would)."""
        resp = self.client.post(
            f"/api/v1/queries/{query_id}/annotation",
            json={"choice": choice, "idempotency_key": uuid.uuid4().hex},
            headers=auth(token),
        )
        assert resp.status_code == 201, resp.text

    def seed_reasons(self, project_id: str, reasons: list[str]) -> None:
        """Another annotator answers one pair per reason (the project's vocabulary grows)."""
        other = create_annotator_token(self.client, self.admin, project_id, name="seeder")
        for reason in reasons:
            query = next_query(self.client, other, project_id)["query"]
            resp = self.client.post(
                f"/api/v1/queries/{query['query_id']}/annotation",
                json={"choice": "left", "rationale": reason},
                headers=auth(other),
            )
            assert resp.status_code == 201, resp.text

    def export(self, project_id: str) -> list[dict[str, Any]]:
        """The project's JSON Lines export, parsed."""
        resp = self.client.get(
            f"/api/v1/projects/{project_id}/export?format=jsonl", headers=auth(self.admin)
        )
        assert resp.status_code == 200, resp.text
        return [json.loads(line) for line in resp.text.splitlines()]


@pytest.fixture(scope="session")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    """The live app (SQLite), shared by the page tests."""
    tmp: Path = tmp_path_factory.mktemp("web")
    url = f"sqlite:///{tmp / 'web.db'}"
    command.upgrade(alembic_config(url), "head")
    app = build_app(Settings(database_url=url, data_dir=tmp / "data", seed=0))
    with TestClient(app) as client, serve(app) as base:
        yield Studio(app, client, base, admin_token(app))


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    """Debian's Chromium, headless."""
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield chromium
        chromium.close()


OpenPage = Callable[..., Page]


@pytest.fixture
def open_page(browser: Browser, studio: Studio) -> Iterator[OpenPage]:
    """Opens the page signed in by link (fresh browser storage each call); no page errors."""
    contexts: list[BrowserContext] = []
    errors: list[str] = []

    def opener(lab: Labelling, width: int = 1280, height: int = 720, pair: bool = True) -> Page:
        context = browser.new_context(viewport={"width": width, "height": height})
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{studio.base}/web/#token={lab.token}")
        if pair:
            wait_pair(page)
        else:
            page.wait_for_selector("#empty:not([hidden])", timeout=15_000)
        return page

    yield opener
    for context in contexts:
        context.close()
    assert errors == []


def wait_pair(page: Page, after: str | None = None) -> str:
    """Wait until a pair (other than ``after``) is on screen and playable; its query id."""
    page.wait_for_function(
        """(after) => { const id = document.getElementById('pair').dataset.queryId;
                        return id && id !== after && !document.getElementById('pair').hidden; }""",
        arg=after,
        timeout=15_000,
    )
    return query_id(page)


def query_id(page: Page) -> str:
    """The id of the pair on screen."""
    value = page.get_attribute("#pair", "data-query-id")
    assert value is not None
    return value


def label(page: Page, key: str, reason: str) -> str:
    """Answer the pair on screen with the keyboard; returns the next pair's id."""
    first = query_id(page)
    page.keyboard.press(key)
    if reason:
        page.keyboard.type(reason)
    page.keyboard.press("Enter")
    if not reason and key != "s":
        page.keyboard.press("Enter")  # past the empty-reason nudge
    return wait_pair(page, after=first)


def wait_saved(page: Page, answered: int) -> None:
    """Wait until the server has acknowledged ``answered`` answers (the progress says so)."""
    wait_text(page, "progress", f"{answered} / ")


def wait_text(page: Page, element_id: str, text: str) -> None:
    """Wait until the element's text contains ``text``."""
    page.wait_for_function(
        "([id, text]) => document.getElementById(id).textContent.includes(text)",
        arg=[element_id, text],
        timeout=15_000,
    )
