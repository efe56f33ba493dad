#!/bin/bash
# ab_units.sh ROUNDS WARM N: units.py (N labels' units of work after WARM, one thread, no HTTP)
# with the code of /work/before and /work/main alternately, a fresh database each run.
HERE=$(cd "$(dirname "$0")" && pwd)
source /work/runs/env.sh
for r in $(seq "$1"); do for T in /work/before /work/main; do
  dropdb -h 127.0.0.1 -U postgres --if-exists units_ab 2>/dev/null
  createdb -h 127.0.0.1 -U postgres units_ab
  echo "$(basename $T) $(cd $T && PYTHONPATH=$T python $HERE/units.py \
    postgresql+psycopg://postgres@127.0.0.1:5432/units_ab "$2" "$3" 2>&1 | tail -1)"
done; done
