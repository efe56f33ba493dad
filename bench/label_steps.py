"""Wall time of each step of a label in one thread: what SQLite's write lock is held for.

A next-query's write transaction holds SQLite's one write lock from its first statement (the
caller's row) to its commit, so the sum of its steps, with the submit's transaction, is the
lock's hold a label with nothing else running; under load it is longer (results/annotation).
Seeds a project as ``bench/api_latency.py`` does; five annotators take turns; the first 20
labels are left out. Run it with ``PYTHONPATH`` at another checkout to compare code.

    PYTHONPATH=. python bench/label_steps.py [--labels 300]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from label_cost import LEASE, seeded

from server.annotation import repository as repo
from server.annotation import service
from server.annotation.router import _served
from server.annotation.schemas import AnnotationCreate
from server.db.base import utcnow
from server.db.models import Annotator, Choice, Project
from server.db.session import make_sessionmaker, unit_of_work
from server.jobs import ThreadDispatcher

WARM = 20
STEPS = ("caller and project", "lease", "progress", "served segments", "commit", "submit")


def measure(labels: int) -> dict[str, float]:
    """Mean wall ms of each step over ``labels`` labels."""
    with seeded(labels) as (settings, pid, engine, who_ids):
        factory, jobs = make_sessionmaker(engine), ThreadDispatcher({})
        rng, totals = random.Random(0), dict.fromkeys(STEPS, 0.0)
        for i in range(labels):
            who_id, marks = who_ids[i % len(who_ids)], []
            with unit_of_work(factory, jobs, durable=False) as session:
                marks.append(time.perf_counter())
                who = session.get_one(Annotator, who_id)
                project = session.get_one(Project, pid)
                now = utcnow()
                marks.append(time.perf_counter())
                held = service.next_query(session, project, who, [], now, LEASE, rng)
                assert held is not None, "the queue ran dry"
                marks.append(time.perf_counter())
                repo.annotator_progress(session, pid, who_id, now)
                marks.append(time.perf_counter())
                _served(session, project, held, settings.video_fps)
                marks.append(time.perf_counter())
            marks.append(time.perf_counter())
            with unit_of_work(factory, jobs) as session:
                who = session.get_one(Annotator, who_id)
                body = AnnotationCreate(choice=(Choice.LEFT, Choice.RIGHT)[i % 2], rationale="r")
                service.submit_annotation(session, who, held.query_id, body, utcnow())
            marks.append(time.perf_counter())
            if i >= WARM:
                for step, start, end in zip(STEPS, marks[:-1], marks[1:], strict=True):
                    totals[step] += end - start
    return {step: total / (labels - WARM) * 1000 for step, total in totals.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=int, default=300)
    args = parser.parse_args()
    steps = measure(args.labels)
    print("| step | wall ms |")
    print("|---|---|")
    for step, ms in steps.items():
        print(f"| {step} | {ms:.2f} |")
    print(f"| next-query's transaction | {sum(list(steps.values())[:5]):.2f} |")
    print(f"| a label's write transactions | {sum(steps.values()):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
