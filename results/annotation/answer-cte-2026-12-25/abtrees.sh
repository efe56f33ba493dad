#!/bin/bash
# abtrees.sh ROUNDS TREE... -- ARGS... : alternate code trees (each a checkout of the
# service, e.g. a `git worktree` of the commit before) on a fresh PostgreSQL database each
# run; ARGS go to bench/api_latency.py. PGPORT_BENCH=5433 goes through delay_proxy.py.
source /work/runs/env.sh
R=$1; shift
TREES=()
while [ "$1" != "--" ]; do TREES+=("$1"); shift; done
shift
for r in $(seq 1 "$R"); do
  for T in "${TREES[@]}"; do
    dropdb -h 127.0.0.1 -U postgres --if-exists benchdb 2>/dev/null
    createdb -h 127.0.0.1 -U postgres benchdb
    echo "## round $r: $T ($(git -C $T log --oneline -1 | cut -c1-7)$([ -n "$(git -C $T status --short server)" ] && echo '+wip'))"
    (cd $T && PYTHONPATH=$T python bench/api_latency.py \
      --database-url postgresql+psycopg://postgres@127.0.0.1:${PGPORT_BENCH:-5432}/benchdb "$@" 2>&1 \
      | grep -v "^database\|autovacuum\|^clients")
  done
done
