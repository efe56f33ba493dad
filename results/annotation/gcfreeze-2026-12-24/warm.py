"""bench/api_latency.py with ``ANALYZE [$ANALYZE_TABLES]`` (what autovacuum does within about a
minute) before each level, and each level's mean time of the lease's two costliest statements
from pg_stat_statements. Usage: PYTHONPATH=TREE python warm.py --database-url URL [args]."""

import os
import sys

import sqlalchemy as sa

import bench.api_latency as b

URL = sys.argv[sys.argv.index("--database-url") + 1]
STATS = """select k, sum(calls), round((sum(total_exec_time) / sum(calls))::numeric, 3)
from (select case when query like 'SELECT queries.project_id%%LIMIT%%' then 'candidates'
  when query like 'SELECT (SELECT annotator_counts.answered%%' then 'progress' else 'other' end k,
  calls, total_exec_time from pg_stat_statements
  where dbid = (select oid from pg_database where datname = current_database())) t
group by k order by k"""
original = b.run_level


def run_level(*args: object, **kwargs: object) -> object:
    """ANALYZE, reset the statement statistics, run the level, print the statements' means."""
    engine = sa.create_engine(URL, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.exec_driver_sql("ANALYZE " + os.environ.get("ANALYZE_TABLES", ""))
        conn.exec_driver_sql("select pg_stat_statements_reset()")
    out = original(*args, **kwargs)
    with engine.connect() as conn:
        rows = conn.exec_driver_sql(STATS).all()
    print("  " + "; ".join(f"{k} {n} calls {ms} ms" for k, n, ms in rows), flush=True)
    engine.dispose()
    return out


b.run_level = run_level  # type: ignore[assignment]
sys.exit(b.main())
