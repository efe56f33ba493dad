"""Cost of a next-query against the queue's size, measured in-process (SQLite and PostgreSQL).

Seeds a project with N open pairs (as ``bench/api_latency.py`` does), then one annotator takes
and answers ``--labels`` queries through the service layer (``next_query``, the progress count,
``submit_annotation``), each in its own transaction as the API runs them. Wall time and this
process's CPU time per next-query are reported: on a shared machine the CPU time of the SQLite
runs is the steadier figure (SQLite runs in this process; PostgreSQL's work is in its server,
so only wall time says anything there). Run it with ``PYTHONPATH`` at another checkout to
measure that code side by side.

    .venv/bin/python bench/lease_scaling.py --sizes 1000 10000 100000 [--postgres URL]
        [--labels 40] [--out results/annotation/lease_scaling.csv]
"""

from __future__ import annotations

import argparse
import csv
import random
import sys
import tempfile
import time
import uuid
from datetime import timedelta
from pathlib import Path

import numpy as np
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


def _admin(url: str, statement: str) -> None:
    engine = sa.create_engine(url, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(sa.text(statement))
    engine.dispose()


def measure(settings: Settings, n_pairs: int, labels: int) -> dict[str, float]:
    """Seed ``n_pairs`` and time ``labels`` next-query + submit rounds of one annotator."""
    project_id, _, _ = seed(settings, n_pairs, 1)
    engine = make_engine(settings.resolved_database_url)
    factory = make_sessionmaker(engine)
    rng = random.Random(0)
    wall, cpu = [], []
    for i in range(labels):
        t0, c0 = time.perf_counter(), time.process_time()
        with factory.begin() as session:
            project = session.get_one(Project, uuid.UUID(project_id))
            annotator = session.scalars(
                sa.select(Annotator).where(Annotator.project_id == project.id)
            ).first()
            assert annotator is not None
            now = utcnow()
            held = service.next_query(session, project, annotator, [], now, LEASE, rng)
            repo.annotator_progress(session, project.id, annotator.id, now)
            assert held is not None, "the queue ran dry"
            query_id, annotator_id = held.query_id, annotator.id
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        with factory.begin() as session:
            who = session.get_one(Annotator, annotator_id)
            choice = (Choice.LEFT, Choice.RIGHT)[i % 2]
            body = AnnotationCreate(choice=choice, rationale=f"reason {i % 5}")
            service.submit_annotation(session, who, query_id, body, utcnow())
    engine.dispose()
    w, c = np.array(wall[1:]) * 1e3, np.array(cpu[1:]) * 1e3  # the first warms caches
    return {
        "next_wall_p50_ms": float(np.percentile(w, 50)),
        "next_wall_p99_ms": float(np.percentile(w, 99)),
        "next_cpu_mean_ms": float(c.mean()),
    }


def main() -> int:
    """Parse arguments, measure every size on every database, print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    parser.add_argument("--labels", type=int, default=40)
    parser.add_argument("--postgres", default="", help="a PostgreSQL URL (a fresh DB is made)")
    parser.add_argument("--label", default="", help="a name for this code (a column)")
    parser.add_argument("--out", type=Path, default=None, help="append rows to this CSV")
    args = parser.parse_args()
    rows = []
    print(f"{'code':>8} {'database':>10} {'open':>7} {'wall p50':>9} {'wall p99':>9} {'cpu':>7}")
    for n in args.sizes:
        for database in ["sqlite"] + (["postgresql"] if args.postgres else []):
            name = f"lease_bench_{uuid.uuid4().hex[:8]}"
            url = args.postgres.rsplit("/", 1)[0] + "/" + name if database == "postgresql" else ""
            if url:
                _admin(args.postgres, f"CREATE DATABASE {name}")
            try:
                with tempfile.TemporaryDirectory() as tmp:
                    settings = Settings(database_url=url, data_dir=Path(tmp))
                    result = measure(settings, n, args.labels)
            finally:
                if url:
                    _admin(args.postgres, f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
            row = {"code": args.label, "database": database, "open_pairs": n, **result}
            rows.append(row)
            print(
                f"{args.label:>8} {database:>10} {n:>7} {result['next_wall_p50_ms']:>9.1f}"
                f" {result['next_wall_p99_ms']:>9.1f} {result['next_cpu_mean_ms']:>7.1f}",
                flush=True,
            )
    if args.out:
        new = not args.out.exists()
        with args.out.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            if new:
                writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
