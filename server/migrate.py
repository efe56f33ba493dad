"""Running the Alembic revisions from code (``recouple serve`` and ``recouple admin migrate``)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

MIGRATIONS = Path(__file__).resolve().parent.parent / "migrations"


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` using the repository's ``migrations`` folder."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["sqlalchemy.url"] = url
    return cfg


def upgrade_database(url: str) -> None:
    """Apply every revision up to head (a no-op on an up-to-date database)."""
    command.upgrade(alembic_config(url), "head")
