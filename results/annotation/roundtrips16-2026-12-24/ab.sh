#!/bin/bash
# ab.sh ROUNDS ARGS... : alternate /work/wtA (before) and /work/main (after) on a fresh PG db
source /work/runs/env.sh
R=$1; shift
for r in $(seq 1 $R); do
  for T in /work/wtA /work/main; do
    dropdb -h 127.0.0.1 -U postgres --if-exists benchdb; createdb -h 127.0.0.1 -U postgres benchdb
    echo "## round $r tree $T ($(git -C $T log --oneline -1 | cut -c1-7)$( [ -n "$(git -C $T status --short server)" ] && echo '+wip'))"
    PYTHONPATH=$T python $T/bench/api_latency.py --database-url postgresql+psycopg://postgres@127.0.0.1:5432/benchdb "$@" 2>&1 | grep -v "^database" 
  done
done
