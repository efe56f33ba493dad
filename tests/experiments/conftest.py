"""Experiment test fixtures: the HTTP simulation runs against a migrated database."""

from tests.server.conftest import clean_db, database_url  # noqa: F401  (shared fixtures)
