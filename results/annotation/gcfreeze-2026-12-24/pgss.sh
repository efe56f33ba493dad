#!/bin/bash
# pgss.sh TREE [args]: bench/api_latency.py on a fresh PostgreSQL database with TREE's code, then the
# means of the lease's candidate scan and progress count from pg_stat_statements (which needs
# shared_preload_libraries = 'pg_stat_statements'), and all statements' time over the leases made
T=$1; shift
dropdb --if-exists -h 127.0.0.1 -U postgres benchdb; createdb -h 127.0.0.1 -U postgres benchdb
psql -h 127.0.0.1 -U postgres -d benchdb -qc "create extension if not exists pg_stat_statements"
PYTHONPATH=$T python $T/bench/api_latency.py --database-url postgresql+psycopg://postgres@127.0.0.1:5432/benchdb "$@" 2>&1 | tail -2
psql -h 127.0.0.1 -U postgres -d benchdb -Atc "select '  pg_stat_statements: ' || string_agg(format('%s %s calls %s ms each', k, calls, round((total_exec_time/calls)::numeric, 3)), '; ') from (select case when query like 'SELECT queries.project_id%LIMIT%' then 'candidates' when query like 'SELECT (SELECT annotator_counts.answered%' then 'progress' end k, sum(calls) calls, sum(total_exec_time) total_exec_time from pg_stat_statements where dbid = (select oid from pg_database where datname='benchdb') group by 1) t where k is not null"
psql -h 127.0.0.1 -U postgres -d benchdb -Atc "select '  all statements' time over the leases: ' || round((sum(total_exec_time) / nullif((select sum(calls) from pg_stat_statements where dbid=(select oid from pg_database where datname='benchdb') and query like 'INSERT INTO annotations%'),0))::numeric, 3) || ' ms a label (seeding included)' from pg_stat_statements where dbid = (select oid from pg_database where datname='benchdb')"
