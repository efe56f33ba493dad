#!/bin/bash
source /work/runs/env.sh
R=$1; N=$2
for r in $(seq 1 $R); do for T in /work/wtA /work/main; do
  dropdb -h 127.0.0.1 -U postgres --if-exists benchdb; createdb -h 127.0.0.1 -U postgres benchdb
  echo "round $r $(git -C $T log --oneline -1 | cut -c1-7)$( [ -n "$(git -C $T status --short server)" ] && echo '+wip'): $(cd $T && PYTHONPATH=$T python /work/main/results/annotation/roundtrips-2026-12-24/uow.py postgresql+psycopg://postgres@127.0.0.1:5432/benchdb $N 2>&1 | tail -1)"
done; done
