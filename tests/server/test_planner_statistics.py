"""PostgreSQL's planner statistics: what a large pair creation refreshes, and what it leaves."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.config import Settings
from tests.server.conftest import build_app
from tests.server.factories import auth, labelling_setup, make_pairs, next_query

pytestmark = pytest.mark.postgres


def _rows_believed(client: TestClient, table: str) -> float:
    """``pg_class.reltuples`` of the test's own table: -1 until it is first analysed."""
    app = client.app
    with app.state.sessionmaker() as session:  # type: ignore[attr-defined]
        stmt = sa.text(
            "SELECT reltuples FROM pg_class WHERE relname = :t"
            " AND relnamespace = current_schema()::regnamespace"
        )
        return float(session.execute(stmt, {"t": table}).scalar_one())


def test_a_large_creation_leaves_an_empty_annotations_table_unanalysed(
    pg_settings: Settings,
) -> None:
    app = build_app(pg_settings)
    with TestClient(app) as client:
        # 1,000 pairs or more: the creation ends with ANALYZE (ANALYZE_AFTER_PAIRS).
        admin, project_id, token = labelling_setup(client, app, n_traj=12, n_pairs=1000)
        assert _rows_believed(client, "queries") == 1000
        # "Empty" statistics would make the first labels' cached plans scan the whole table
        # for each candidate's room; never analysed, the planner assumes some size.
        assert _rows_believed(client, "annotations") == -1
        query = next_query(client, token, project_id)["query"]
        resp = client.post(
            f"/api/v1/queries/{query['query_id']}/annotation",
            json={"choice": "left", "rationale": ""},
            headers=auth(token),
        )
        assert resp.status_code == 201, resp.text
        make_pairs(client, admin, project_id, 1000, seed=1)
        assert _rows_believed(client, "annotations") == 1  # analysed once it holds answers
