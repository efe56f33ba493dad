"""The startup log's warnings about the database's configuration
(server.db.session.database_warnings)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.session import database_warnings, make_engine
from server.main import create_app


def test_startup_warns_when_postgresqls_autovacuum_is_off(
    database_url: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The startup log says so when autovacuum is off (each lease then slows as answers come
    in), read from the server itself; SQLite and a server with it on give no warning."""
    engine = make_engine(database_url)
    try:
        expected = False
        if engine.dialect.name == "postgresql":
            with engine.connect() as connection:
                expected = connection.exec_driver_sql("SHOW autovacuum").scalar_one() != "on"
        assert bool(database_warnings(engine)) == expected
    finally:
        engine.dispose()
    app = create_app(Settings(data_dir=tmp_path, database_url=database_url))
    with caplog.at_level(logging.WARNING, logger="server.main"), TestClient(app):
        pass  # the app's startup and shutdown only
    logged = [r.getMessage() for r in caplog.records if r.name == "server.main"]
    assert any("autovacuum is off" in m for m in logged) == expected
