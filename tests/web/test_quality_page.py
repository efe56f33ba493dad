"""The admin's quality page in real Chromium: the report's rows, and saving the settings."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient
from playwright.sync_api import Browser

from server.config import Settings
from tests.server.conftest import alembic_config, build_app
from tests.server.factories import admin_token, auth, create_annotator_token, labelling_setup
from tests.server.factories import next_query as serve_next
from tests.server.live import serve

pytestmark = pytest.mark.browser


@pytest.fixture
def page_app(tmp_path: Path) -> Iterator[tuple[FastAPI, TestClient]]:
    """The app on a migrated SQLite file, with a client."""
    url = f"sqlite:///{tmp_path / 'web.db'}"
    command.upgrade(alembic_config(url), "head")
    app = build_app(Settings(database_url=url, data_dir=tmp_path / "data", seed=0))
    with TestClient(app) as client:
        yield app, client


def _answer_all(client: TestClient, token: str, project_id: str, choice: str) -> None:
    while (query := serve_next(client, token, project_id)["query"]) is not None:
        resp = client.post(
            f"/api/v1/queries/{query['query_id']}/annotation",
            json={"choice": choice, "rationale": ""},
            headers=auth(token),
        )
        assert resp.status_code == 201


def test_quality_page_shows_the_report_and_saves_settings(
    page_app: tuple[FastAPI, TestClient], browser: Browser
) -> None:
    app, client = page_app
    admin, project_id, first = labelling_setup(client, app, n_pairs=3, required_annotations=2)
    second = create_annotator_token(client, admin, project_id, name="second")
    _answer_all(client, first, project_id, "left")
    _answer_all(client, second, project_id, "right")
    with serve(app) as base:
        page = browser.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{base}/web/quality.html#token={admin_token(app, name='page')}")
        page.wait_for_selector("#rows tr:nth-child(2)", timeout=15_000)
        rows = page.inner_text("#rows")
        assert "ann" in rows and "second" in rows and "empty_rationales" in rows
        assert "alpha" in page.inner_text("#alpha") and "3 pairs" in page.inner_text("#alpha")
        assert "token" not in page.url
        page.check("#exclude_flagged")
        page.fill("#gold_rate", "0.1")
        page.click("#settings button[type=submit]")
        page.wait_for_function("() => document.getElementById('status').textContent === 'Saved.'")
        page.close()
    assert errors == []
    stored = client.get(f"/api/v1/projects/{project_id}/quality-settings", headers=auth(admin))
    assert stored.json() == {"gold_rate": 0.1, "repeat_rate": 0.05, "exclude_flagged": True}
