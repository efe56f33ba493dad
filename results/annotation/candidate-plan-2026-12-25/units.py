"""N labels as the fast path's units of work (lease, then answer) on this one thread, no HTTP,
after WARM labels: this thread's CPU, the wall time and the CPU of PostgreSQL's processes, a
label (answer-cte-2026-12-25/units.py, with the warm-up and PostgreSQL's CPU added).

    python units.py DATABASE_URL WARM N
"""

import random
import sys
import tempfile
import time
import uuid
from pathlib import Path

import psutil
from fastapi.testclient import TestClient

from bench.api_latency import seed
from server.annotation.router import LEASE_IS_DURABLE, answer_work, lease_work
from server.annotation.schemas import AnnotationCreate, NextQueryRequest
from server.config import Settings
from server.deps import holder_of, run_as_caller
from server.main import create_app
from server.security import hash_token


def postgres_cpu() -> float:
    """CPU seconds of PostgreSQL's live processes and of its ended ones (the postmaster's
    children's times)."""
    procs = [p for p in psutil.process_iter(["name"]) if "postgres" in (p.info["name"] or "")]
    pids = {p.pid for p in procs}
    live = sum(sum(p.cpu_times()[:2]) for p in procs)
    return live + sum(sum(p.cpu_times()[2:4]) for p in procs if p.ppid() not in pids)


url, warm, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
settings = Settings(data_dir=Path(tempfile.mkdtemp()), database_url=url)
project_id, tokens, _ = seed(settings, 2 * (warm + n) + 100, 1)
app = create_app(settings)
with TestClient(app):
    state, rng = app.state, random.Random(0)
    caller = holder_of(state, hash_token(tokens[0]))

    def label(i: int) -> None:
        lease = lease_work(uuid.UUID(project_id), NextQueryRequest(exclude=[]), settings, rng)
        served = run_as_caller(state, caller, lease, LEASE_IS_DURABLE)
        body = AnnotationCreate(choice="left", rationale=f"reason {i % 7}")
        run_as_caller(state, caller, answer_work(served.query.query_id, body), True)

    for i in range(warm):
        label(i)
    pg, cpu, wall = postgres_cpu(), time.thread_time(), time.perf_counter()
    for i in range(n):
        label(warm + i)
    cpu, wall = time.thread_time() - cpu, time.perf_counter() - wall
    pg = postgres_cpu() - pg
print(
    f"{n} labels after {warm}: thread CPU {1000 * cpu / n:.3f} wall {1000 * wall / n:.3f}"
    f" postgres CPU {1000 * pg / n:.3f} ms a label"
)
