"""PostgreSQL connections the server ended are replaced without a failed request, and
without a pre-ping round trip (server.db.session._configure_postgresql)."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.config import Settings
from server.db.session import APP_NAME, make_engine, with_commit
from tests.server.conftest import PG_ENV, build_app
from tests.server.factories import auth, labelling_setup, next_query
from tests.services import require_env

pytestmark = pytest.mark.postgres


def _end_our_idle_connections() -> int:
    """pg_terminate_backend on every idle connection of the service (as a restart or an
    administrator would), waiting for each to end; how many there were."""
    (base,) = require_env(PG_ENV)
    admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            ended = conn.exec_driver_sql(
                "SELECT count(*) FILTER (WHERE pg_terminate_backend(pid, 5000))"
                " FROM pg_stat_activity WHERE application_name = %(name)s AND state = 'idle'",
                {"name": APP_NAME},
            ).scalar_one()
    finally:
        admin.dispose()
    return int(ended)


def test_requests_after_the_server_ended_the_pooled_connections_succeed(
    pg_settings: Settings,
) -> None:
    app = build_app(pg_settings)
    with TestClient(app) as client:
        admin, project_id, token = labelling_setup(client, app)
        next_query(client, token, project_id)
        assert _end_our_idle_connections() >= 1
        for _ in range(3):  # each checkout may meet an ended connection
            served = next_query(client, token, project_id)["query"]
            answer = {"choice": "left", "rationale": "the cube is larger"}
            resp = client.post(
                f"/api/v1/queries/{served['query_id']}/annotation", json=answer, headers=auth(token)
            )
            assert resp.status_code == 201, resp.text
        resp = client.get(f"/api/v1/projects/{project_id}", headers=auth(admin))
        assert resp.status_code == 200, resp.text


def test_the_service_names_its_connections_unless_the_url_does(pg_settings: Settings) -> None:
    url = pg_settings.resolved_database_url
    for given, expected in ((url, APP_NAME), (f"{url}&application_name=mine", "mine")):
        engine = make_engine(given)
        try:
            with engine.connect() as conn:
                name = conn.exec_driver_sql("SELECT current_setting('application_name')")
                assert name.scalar_one() == expected
        finally:
            engine.dispose()


def test_a_statement_sent_with_the_commit_fails_the_commit_and_leaves_nothing(
    pg_settings: Settings,
) -> None:
    """with_commit: the queued statement goes in the COMMIT's query; when it fails, so does
    the commit, nothing of the transaction is stored, and the connection's next transaction
    finds nothing left queued."""
    engine = make_engine(pg_settings.resolved_database_url)
    bad = sa.text("INSERT INTO no_such_table VALUES (:x)")
    try:
        with engine.connect() as conn:
            conn.exec_driver_sql("CREATE TEMP TABLE kept (x int)")
            conn.commit()
            assert not with_commit(conn, bad, {"x": 1})  # no transaction open on the driver
            conn.exec_driver_sql("INSERT INTO kept VALUES (1)")
            assert with_commit(conn, bad, {"x": 1})
            with pytest.raises(sa.exc.ProgrammingError, match="no_such_table"):
                conn.commit()
            conn.rollback()
            assert conn.exec_driver_sql("SELECT count(*) FROM kept").scalar_one() == 0
            conn.commit()
            # A good one goes in, last, in the same transaction as the rest.
            conn.exec_driver_sql("INSERT INTO kept VALUES (2)")
            good = sa.text("INSERT INTO kept VALUES (:x)")
            assert with_commit(conn, good, {"x": 3})
            conn.commit()
            rows = conn.exec_driver_sql("SELECT x FROM kept ORDER BY x").scalars().all()
            assert rows == [2, 3]
            conn.exec_driver_sql("SELECT 1")
            with pytest.raises(TypeError, match="UUIDs and integers only"):
                with_commit(conn, good, {"x": "3"})  # text would need quoting: refused
            conn.rollback()
    finally:
        engine.dispose()
