"""Per-label cost of the labelling units of work, in-process, one thread, on PostgreSQL.

Seeds a project (bench/api_latency.seed), then for N labels runs the lease and the answer
units of work as the fast path does (``run_as_caller``), and prints, for each 1,000 labels and
then for all, this process's CPU, the PostgreSQL server's processes' CPU (all of them, psutil;
added on 2026-12-24 in the twenty-fifth session, after uow_ab.txt here was taken) and the wall
time, in ms a label. ``TABLE_AV="..."``: storage parameters set on annotations and queries
before the labelling (../roundtrips16-2026-12-24/vacuum_chunks.txt).

    python results/annotation/roundtrips-2026-12-24/uow.py postgresql+psycopg://.../benchdb 600
"""

import os
import sys
import tempfile
import time
import uuid
from pathlib import Path

import psutil
import sqlalchemy as sa
from fastapi.testclient import TestClient

from bench.api_latency import seed
from server.annotation.router import LEASE_IS_DURABLE, answer_work, lease_work
from server.annotation.schemas import AnnotationCreate, NextQueryRequest
from server.config import Settings
from server.db.models import Annotator
from server.deps import run_as_caller
from server.main import create_app
from server.security import hash_token

WARM = 30
url, n = sys.argv[1], int(sys.argv[2])
settings = Settings(data_dir=Path(tempfile.mkdtemp()), database_url=url)
project_id, tokens, _ = seed(settings, n + 50, 1)
if os.environ.get("TABLE_AV"):
    eng = sa.create_engine(url)
    with eng.begin() as c:
        for t in ("annotations", "queries"):
            c.exec_driver_sql(f"ALTER TABLE {t} SET ({os.environ['TABLE_AV']})")
    eng.dispose()
app = create_app(settings)
with TestClient(app):
    state = app.state
    with state.sessionmaker() as session:
        digest = hash_token(tokens[0])
        who = sa.select(Annotator.id).where(Annotator.token_hash == digest)
        caller = session.scalars(who).one()
    body = NextQueryRequest(exclude=[])

    def label(i: int) -> None:
        work = lease_work(uuid.UUID(project_id), body, state.settings, state.rng)
        served = run_as_caller(state, caller, work, LEASE_IS_DURABLE)
        assert served.query is not None
        answer = AnnotationCreate(choice=("left", "right", "equal")[i % 3], rationale=f"r {i % 7}")
        run_as_caller(state, caller, answer_work(served.query.query_id, answer), True)

    for i in range(WARM):
        label(i)

    def server_cpu() -> float:
        total = 0.0
        for proc in psutil.process_iter(["name", "cpu_times"]):
            if proc.info["name"] and proc.info["name"].startswith("postgres"):
                times = proc.info["cpu_times"]
                total += times.user + times.system
        return total

    pg, cpu, wall = server_cpu(), time.process_time(), time.perf_counter()
    chunk = [server_cpu(), time.process_time(), time.perf_counter()]
    for i in range(WARM, n):
        label(i)
        if (i - WARM + 1) % 1000 == 0:
            now = [server_cpu(), time.process_time(), time.perf_counter()]
            d = [b - a for a, b in zip(chunk, now, strict=True)]
            print(
                f"labels to {i + 1}: app CPU {d[1]:.3f} ms, PostgreSQL CPU {d[0]:.3f},"
                f" wall {d[2]:.3f} ms a label",
                flush=True,
            )
            chunk = now
    cpu, wall, k = time.process_time() - cpu, time.perf_counter() - wall, n - WARM
    pg = server_cpu() - pg
    print(
        f"labels {k}: CPU {cpu / k * 1000:.3f} ms/label, PostgreSQL CPU {pg / k * 1000:.3f},"
        f" wall {wall / k * 1000:.3f} ms/label"
    )
