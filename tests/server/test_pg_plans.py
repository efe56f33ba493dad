"""PostgreSQL keeps one plan for the lease's candidate scan instead of planning it at every
lease (server.annotation.repository, ``_CANDIDATES``)."""

from __future__ import annotations

import uuid

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.annotation import repository as repo
from server.annotation.service import LOCK_BATCH
from server.config import Settings
from server.db.base import utcnow
from server.db.models import Annotator
from tests.server.conftest import build_app
from tests.server.factories import labelling_setup

pytestmark = pytest.mark.postgres

_PLANS = (
    "SELECT generic_plans, custom_plans FROM pg_prepared_statements"
    " WHERE statement LIKE '%%FOR UPDATE OF queries SKIP LOCKED%%'"
)


@pytest.mark.parametrize("limit", [1, LOCK_BATCH])
def test_the_candidate_scan_is_planned_once_not_at_every_lease(
    pg_settings: Settings, limit: int
) -> None:
    """With the LIMIT a parameter, the generic plan was costed for a tenth of the queue (here
    300 pairs) and never chosen: each of the scans was a custom plan, planned anew."""
    app = build_app(pg_settings)
    with TestClient(app) as client:
        _, project_id, _ = labelling_setup(client, app, n_traj=6, n_pairs=300)
        with app.state.sessionmaker() as session:
            (who,) = session.scalars(
                sa.select(Annotator).where(Annotator.project_id == uuid.UUID(project_id))
            )
            pid, now = uuid.UUID(project_id), utcnow()
            repo.refresh_statistics(session)  # the queue's size, as autovacuum would tell it
            first = repo.lock_candidates(session, pid, who.id, now, [], limit)
            for _ in range(19):  # on one connection: its prepared statements
                assert repo.lock_candidates(session, pid, who.id, now, [], limit) == first
            assert len(first) == limit
            ((generic, custom),) = session.connection().exec_driver_sql(_PLANS).all()
            session.rollback()
    # Prepared (psycopg's threshold), PostgreSQL plans a statement custom 5 times, then
    # compares the generic plan's cost with theirs and keeps the generic one when no dearer.
    assert custom <= 5 and generic >= 10, (generic, custom)
