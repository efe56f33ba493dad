"""The Alembic revisions: upgrade, downgrade, upgrade again, and no drift from the models."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from server.db.base import Base
from tests.server.conftest import alembic_config


def _diff(url: str) -> list[object]:
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        diff = compare_metadata(ctx, Base.metadata)
    engine.dispose()
    return list(diff)


def _tables(url: str) -> set[str]:
    engine = sa.create_engine(url)
    names = set(sa.inspect(engine).get_table_names())
    engine.dispose()
    return names - {"alembic_version"}


@pytest.mark.usefixtures("clean_db")
def test_upgrade_downgrade_upgrade_without_drift(database_url: str) -> None:
    cfg = alembic_config(database_url)
    assert _diff(database_url) == []
    command.downgrade(cfg, "base")
    assert _tables(database_url) == set()
    command.upgrade(cfg, "head")
    assert _tables(database_url) == set(Base.metadata.tables)
    assert _diff(database_url) == []
