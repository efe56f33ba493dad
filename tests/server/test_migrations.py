"""The Alembic revisions: upgrade, downgrade, upgrade again, and no drift from the models."""

from __future__ import annotations

import uuid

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
    "(project_id, priority DESC, created_at, id) WHERE answered_count < required_annotations",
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


@pytest.mark.usefixtures("clean_db")
def test_the_full_pair_count_moves_into_its_shards_and_back(database_url: str) -> None:
    """0010 carries each project's count of filled pairs over to ``full_pair_counts`` (the
    progress count reads their sum), and its downgrade puts the sum back in the column."""
    cfg = alembic_config(database_url)
    command.downgrade(cfg, "0009")
    engine = sa.create_engine(database_url)
    insert = (
        "INSERT INTO projects (id, name, task_text, rationale_prompt, observation_kind,"
        " observation_shape, action_dim, segment_length, full_pair_count, labelled_pair_count,"
        " guidelines, render_size, created_at) VALUES (:id, :name, 't', 'p', 'state', '[3]', 2,"
        " 10, :full, 9, '', 256, CURRENT_TIMESTAMP)"
    )
    project_id = sa.bindparam("id", type_=sa.Uuid())
    with engine.begin() as conn:
        for name, full in (("p0", 7), ("p1", 0)):
            row = {"id": uuid.uuid4(), "name": name, "full": full}
            conn.execute(sa.text(insert).bindparams(project_id), row)
    command.upgrade(cfg, "head")
    by_name = (
        "SELECT p.name, sum(f.pairs) FROM full_pair_counts f"
        " JOIN projects p ON p.id = f.project_id GROUP BY p.name"
    )
    with engine.begin() as conn:
        assert dict(conn.execute(sa.text(by_name)).all()) == {"p0": 7, "p1": 0}
        conn.execute(
            sa.text(
                "INSERT INTO full_pair_counts (project_id, shard, pairs)"
                " SELECT id, 3, 2 FROM projects WHERE name = 'p0'"
            )
        )
    command.downgrade(cfg, "0009")
    with engine.begin() as conn:
        kept: dict[str, int] = dict(
            conn.execute(sa.text("SELECT name, full_pair_count FROM projects")).all()
        )
    engine.dispose()
    command.upgrade(cfg, "head")
    assert kept == {"p0": 9, "p1": 0}
