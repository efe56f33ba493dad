"""ByKey.get's CPU, a base commit's server/db/prepared.py against the working tree's,
alternated in one process (8 rounds of 1000 gets each of a Project, Query and Segment, the
session emptied before each get, so every get runs its statement and attaches an object).

    git worktree add /tmp/base <base commit>
    python results/annotation/roundtrips-2026-12-24/loader_ab.py sqlite:////tmp/lab.db
"""

import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.orm import Session

from bench.api_latency import seed
from server.config import Settings
from server.db import prepared as new
from server.db.models import Project, Query, Segment
from server.db.session import make_engine

spec = importlib.util.spec_from_file_location("prepared_base", "/tmp/base/server/db/prepared.py")
base = importlib.util.module_from_spec(spec)
spec.loader.exec_module(base)

url = sys.argv[1]
settings = Settings(data_dir=Path(tempfile.mkdtemp()), database_url=url)
seed(settings, 300, 1)
engine = make_engine(settings.resolved_database_url)
N = 1000
with Session(engine) as session:
    keys = {
        m: list(session.scalars(sa.select(sa.inspect(m).primary_key[0]).limit(50)))
        for m in (Project, Query, Segment)
    }
    print({m.__name__: len(k) for m, k in keys.items()})
    loaders = {"base": {m: base.ByKey(m) for m in keys}, "new": {m: new.ByKey(m) for m in keys}}
    res = {"base": [], "new": []}
    for r in range(8):
        for side in ("base", "new") if r % 2 == 0 else ("new", "base"):
            t = time.process_time()
            for i in range(N):
                for m, ks in keys.items():
                    session.expunge_all()
                    loaders[side][m].get(session, ks[i % len(ks)])
            res[side].append((time.process_time() - t) / (N * len(keys)) * 1e6)
    print(
        "pairs new/base:", [round(n / b, 2) for n, b in zip(res["new"], res["base"], strict=True)]
    )
    for side, v in res.items():
        v.sort()
        median = round(v[len(v) // 2], 1)
        print(side, "µs CPU per get (median of 8):", median, [round(x, 1) for x in v])
