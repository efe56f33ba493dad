"""N labels as the fast path's units of work (lease, then answer) run on this one thread,
no HTTP: the database side of a label alone, for counting its instructions under callgrind
(CALLGRIND=1 instruments the loop only) or timing it."""

import os
import random
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from fastapi.testclient import TestClient

from bench.api_latency import seed
from server.annotation.router import LEASE_IS_DURABLE, answer_work, lease_work
from server.annotation.schemas import AnnotationCreate, NextQueryRequest
from server.config import Settings
from server.deps import holder_of, run_as_caller
from server.main import create_app
from server.security import hash_token

url, n = sys.argv[1], int(sys.argv[2])
settings = Settings(data_dir=Path(tempfile.mkdtemp()), database_url=url)
project_id, tokens, _ = seed(settings, 300, 1)
app = create_app(settings)
with TestClient(app):
    state, rng = app.state, random.Random(0)
    caller = holder_of(state, hash_token(tokens[0]))
    grind = os.environ.get("CALLGRIND") == "1"
    if grind:
        subprocess.run(["callgrind_control", "-i", "on", str(os.getpid())], check=True)
    cpu = time.process_time()
    for i in range(n):
        lease = lease_work(uuid.UUID(project_id), NextQueryRequest(exclude=[]), settings, rng)
        served = run_as_caller(state, caller, lease, LEASE_IS_DURABLE)
        body = AnnotationCreate(choice="left", rationale=f"reason {i % 7}")
        run_as_caller(state, caller, answer_work(served.query.query_id, body), True)
    cpu = time.process_time() - cpu
    if grind:
        subprocess.run(["callgrind_control", "-i", "off", str(os.getpid())], check=True)
print(f"{n} labels: process CPU {1000 * cpu / n:.3f} ms a label")
