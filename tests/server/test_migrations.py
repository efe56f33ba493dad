"""The Alembic revisions: upgrade, downgrade, upgrade again, and no drift from the models."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from server.db.base import Base
from tests.server.conftest import alembic_config

#: Indexes with a descending column. SQLite's reflection drops the direction, so Alembic can
#: only compare them approximately there; the test reads their definition from sqlite_master.
DESC_INDEXES = {
    "ix_queries_serving": "CREATE INDEX ix_queries_serving ON queries "
    "(project_id, priority DESC, created_at, id)",
}


def _skip_desc_on_sqlite(
    obj: object, name: str | None, type_: str, reflected: bool, compare_to: object
) -> bool:
    return not (type_ == "index" and name in DESC_INDEXES)


def _diff(url: str) -> list[object]:
    engine = sa.create_engine(url)
    opts: dict[str, object] = {"compare_type": True}
    if engine.dialect.name == "sqlite":
        opts["include_object"] = _skip_desc_on_sqlite
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts=opts)
        diff = list(compare_metadata(ctx, Base.metadata))
        if engine.dialect.name == "sqlite":
            diff += _desc_index_drift(conn)
    engine.dispose()
    return diff


def _desc_index_drift(conn: sa.Connection) -> list[object]:
    """The descending indexes whose SQLite definition is missing or differs."""
    found: dict[str, str] = dict(
        conn.execute(sa.text("SELECT name, sql FROM sqlite_master WHERE type = 'index'")).all()
    )
    drift: list[object] = []
    for name, sql in DESC_INDEXES.items():
        if " ".join(str(found.get(name, "")).replace('"', "").split()) != sql:
            drift.append(("index differs", name, found.get(name)))
    model = {ix.name for table in Base.metadata.tables.values() for ix in table.indexes}
    drift += [("index not in DESC_INDEXES' models", n) for n in DESC_INDEXES if n not in model]
    return drift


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
