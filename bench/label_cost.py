"""CPU time and SQLAlchemy-executed statements of one label in-process: next-query (with the
progress count and the served pair's segments, as the route does) and submit, through the
service layer.

Seeds a project (as ``bench/api_latency.py`` does) with ``--labels`` + 200 open pairs and five
annotators, who take turns; each step runs in its own transaction, as the API runs them. The
first 10 labels are left out. SQLite runs in this process, so its work is in the CPU time: on a
shared machine this is the steadier figure. The statement counts are those the engine's
``before_cursor_execute`` event sees: the serving path's prepared statements
(``server.db.prepared``) run on the DB-API cursor and are not among them. Run it with
``PYTHONPATH`` at another checkout to measure that code side by side.

    PYTHONPATH=. .venv/bin/python bench/label_cost.py [--labels 300 1200]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path

import sqlalchemy as sa

sys.path.insert(0, str(Path(__file__).resolve().parent))
from api_latency import seed

from server.annotation import repository as repo
from server.annotation import service
from server.annotation.schemas import AnnotationCreate
from server.config import Settings
from server.db.base import utcnow
from server.db.models import Annotator, Choice, Project
from server.db.session import make_engine, make_sessionmaker

LEASE = timedelta(seconds=600)
WARM = 10


@contextmanager
def seeded(labels: int) -> Iterator[tuple[Settings, uuid.UUID, sa.Engine, list[uuid.UUID]]]:
    """A SQLite project in a temporary folder with ``labels`` + 200 open pairs and five
    annotators: (settings, project id, engine, annotator ids)."""
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(database_url="", data_dir=Path(tmp))
        project_id, _, _ = seed(settings, labels + 200, 5)
        pid = uuid.UUID(project_id)
        engine = make_engine(settings.resolved_database_url)
        with engine.connect() as conn:
            who = list(conn.scalars(sa.select(Annotator.id).where(Annotator.project_id == pid)))
        try:
            yield settings, pid, engine, who
        finally:
            engine.dispose()


def measure(labels: int) -> dict[str, float]:
    """Mean CPU ms and statements per next-query and per submit over ``labels`` labels."""
    with seeded(labels) as (_, pid, engine, who_ids):
        statements = [0]

        def count(*_: object) -> None:
            statements[0] += 1

        sa.event.listen(engine, "before_cursor_execute", count)
        factory = make_sessionmaker(engine)
        rng = random.Random(0)
        totals = {"next_cpu": 0.0, "submit_cpu": 0.0, "next_sql": 0.0, "submit_sql": 0.0}
        for i in range(labels):
            who_id = who_ids[i % len(who_ids)]
            c0, s0 = time.process_time(), statements[0]
            with factory.begin() as session:
                project = session.get_one(Project, pid)
                who = session.get_one(Annotator, who_id)
                now = utcnow()
                held = service.next_query(session, project, who, [], now, LEASE, rng)
                assert held is not None, "the queue ran dry"
                repo.annotator_progress(session, pid, who_id, now)
                service.shown_segments(session, held)
                query_id = held.query_id
            c1, s1 = time.process_time(), statements[0]
            with factory.begin() as session:
                who = session.get_one(Annotator, who_id)
                choice = (Choice.LEFT, Choice.RIGHT)[i % 2]
                body = AnnotationCreate(choice=choice, rationale=f"reason {i % 5}")
                service.submit_annotation(session, who, query_id, body, utcnow())
            if i >= WARM:
                totals["next_cpu"] += c1 - c0
                totals["submit_cpu"] += time.process_time() - c1
                totals["next_sql"] += s1 - s0
                totals["submit_sql"] += statements[0] - s1
    n = labels - WARM
    return {k: v / n * (1000 if k.endswith("cpu") else 1) for k, v in totals.items()}


def main() -> int:
    """Measure every size and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=int, nargs="+", default=[300, 1200])
    args = parser.parse_args()
    print(
        "| labels | next CPU ms | next SQLAlchemy statements | submit CPU ms"
        " | submit SQLAlchemy statements |"
    )
    print("|---|---|---|---|---|")
    for labels in args.labels:
        r = measure(labels)
        print(
            f"| {labels} | {r['next_cpu']:.2f} | {r['next_sql']:.1f} | {r['submit_cpu']:.2f}"
            f" | {r['submit_sql']:.1f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
