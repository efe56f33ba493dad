#!/bin/bash
# abtrees_pgcpu.sh ROUNDS TREE... -- ARGS... : answer-cte-2026-12-25/abtrees.sh (code trees
# alternated, a fresh PostgreSQL database each run, ARGS to bench/api_latency.py), with the CPU
# seconds PostgreSQL's processes spent in each run (seeding included) printed after it.
source /work/runs/env.sh
R=$1; shift
TREES=()
while [ "$1" != "--" ]; do TREES+=("$1"); shift; done
shift
# The live processes' CPU, and what the ended ones (each connection's backend) left in the
# postmaster's children's times.
pgcpu() { python -c "
import psutil
procs = [p for p in psutil.process_iter(['name']) if 'postgres' in (p.info['name'] or '')]
top = [p for p in procs if p.ppid() not in {q.pid for q in procs}]
print(sum(sum(p.cpu_times()[:2]) for p in procs) + sum(sum(p.cpu_times()[2:4]) for p in top))"; }
for r in $(seq 1 "$R"); do
  for T in "${TREES[@]}"; do
    dropdb -h 127.0.0.1 -U postgres --if-exists benchdb 2>/dev/null
    createdb -h 127.0.0.1 -U postgres benchdb
    echo "## round $r: $T ($(git -C $T log --oneline -1 | cut -c1-7)$([ -n "$(git -C $T status --short server)" ] && echo '+wip'))"
    before=$(pgcpu)
    (cd $T && PYTHONPATH=$T python bench/api_latency.py \
      --database-url postgresql+psycopg://postgres@127.0.0.1:5432/benchdb "$@" 2>&1 \
      | grep -v "^database\|autovacuum\|^clients")
    echo "   postgres CPU in the run: $(python -c "print(f'{$(pgcpu) - $before:.2f}')") s"
  done
done
