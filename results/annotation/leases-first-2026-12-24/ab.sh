#!/bin/bash
# ab.sh ROUNDS SETTING... -- ARGS... : alternate settings of one tree (each SETTING a string of
# environment assignments for the service, "" for the defaults) on a fresh PostgreSQL database
# each run; ARGS go to bench/api_latency.py.
source /work/runs/env.sh
R=$1; shift
SETTINGS=()
while [ "$1" != "--" ]; do SETTINGS+=("$1"); shift; done
shift
for r in $(seq 1 "$R"); do
  for S in "${SETTINGS[@]}"; do
    dropdb -h 127.0.0.1 -U postgres --if-exists benchdb 2>/dev/null
    createdb -h 127.0.0.1 -U postgres benchdb
    echo "## round $r: ${S:-defaults} ($(git log --oneline -1 | cut -c1-7)$([ -n "$(git status --short server)" ] && echo '+wip'))"
    env $S python bench/api_latency.py \
      --database-url postgresql+psycopg://postgres@127.0.0.1:5432/benchdb "$@" 2>&1 \
      | grep -v "^database\|autovacuum\|^clients"
  done
done
