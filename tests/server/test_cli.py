"""``recouple serve`` / ``recouple admin`` argument parsing and the admin commands."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import sqlalchemy as sa

from server.cli import (
    _route_to_celery,
    create_served_app,
    register,
    run_create_token,
    run_migrate,
)
from server.config import Settings, get_settings
from server.db.models import Annotator, Role
from server.jobs import RENDER_TRAJECTORY, ThreadDispatcher
from server.main import create_app
from server.security import hash_token


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="recouple")
    register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_serve_arguments() -> None:
    args = _parse(["serve", "--host", "0.0.0.0", "--port", "9000", "--demo"])
    assert (args.host, args.port, args.demo, args.no_migrate) == ("0.0.0.0", 9000, True, False)
    assert args.handler.__name__ == "run_serve" and args.workers == 1
    assert _parse(["serve", "--workers", "3"]).workers == 3


def test_each_worker_process_builds_the_served_app(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RECOUPLE_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        app = create_served_app()
    finally:
        get_settings.cache_clear()
    assert app.state.settings.data_dir == tmp_path
    assert "recouple.train_reward_model" in app.state.dispatcher.routed
    app.state.dispatcher.fallback.shutdown()


@pytest.mark.parametrize("in_api", [False, True])
def test_serve_sends_renders_to_the_worker_unless_told_to_render_in_the_api(
    tmp_path: Path, in_api: bool
) -> None:
    settings = Settings(data_dir=tmp_path, render_in_api=in_api)
    app = create_app(settings)
    threads = _route_to_celery(app, settings)
    dispatcher = app.state.dispatcher
    assert isinstance(threads, ThreadDispatcher) and dispatcher.fallback is threads
    assert "recouple.train_reward_model" in dispatcher.routed
    assert (RENDER_TRAJECTORY in dispatcher.routed) is not in_api
    threads.shutdown()


def test_migrate_then_create_tokens(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    settings = Settings(data_dir=tmp_path / "d")
    assert run_migrate(_parse(["admin", "migrate"]), settings) == 0
    args_list = ["admin", "create-token", "--name", "ops", "--token", "rcp_fixed"]
    args = _parse(args_list)
    assert run_create_token(args, settings) == 0
    assert capsys.readouterr().out.strip().endswith("rcp_fixed")
    assert run_create_token(args, settings) == 1  # the same token twice
    assert "already in use" in capsys.readouterr().err
    assert run_create_token(_parse([*args_list, "--exist-ok"]), settings) == 0
    annotator = _parse(["admin", "create-token", "--name", "x", "--role", "annotator"])
    assert run_create_token(annotator, settings) == 2
    engine = sa.create_engine(settings.resolved_database_url)
    with engine.connect() as conn:
        row = conn.execute(sa.select(Annotator.role, Annotator.token_hash)).one()
    engine.dispose()
    assert row.role is Role.ADMIN and row.token_hash == hash_token("rcp_fixed")
