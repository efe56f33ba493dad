#!/bin/bash
# sweep.sh ROUNDS "DELAYS_MS" "SETTINGS..." -- ARGS... : for each delay each way (0: loopback,
# no proxy), alternate the service settings (each a string of environment assignments, "" for
# the defaults) on a fresh PostgreSQL database a run, through
# ../answer-cte-2026-12-25/delay_proxy.py on port 5433; ARGS go to bench/api_latency.py.
# Prints, per delay, the round trip the fast path would measure.
source /work/runs/env.sh
HERE=$(dirname "$(readlink -f "$0")")
R=$1; DELAYS=$2; shift 2
SETTINGS=()
while [ "$1" != "--" ]; do SETTINGS+=("$1"); shift; done
shift
for D in $DELAYS; do
  PORT=5432
  if [ "$D" != 0 ]; then
    python "$HERE/../answer-cte-2026-12-25/delay_proxy.py" 5433 5432 "$D" & PROXY=$!
    PORT=5433; sleep 1
  fi
  URL=postgresql+psycopg://postgres@127.0.0.1:$PORT
  python - "$URL/postgres" <<'PY'
import sys
import sqlalchemy as sa
from server.annotation.fast_path import measure_round_trip, threads_for
engine = sa.create_engine(sys.argv[1])
trips = [measure_round_trip(engine) for _ in range(5)]
print(f"# round trip (fastest of 21, 5 times): {' '.join(f'{t * 1000:.3f}' for t in trips)} ms;"
      f" threads_for: {' '.join(str(threads_for(t)) for t in trips)}")
PY
  for r in $(seq 1 "$R"); do
    for S in "${SETTINGS[@]}"; do
      dropdb -h 127.0.0.1 -U postgres --if-exists benchdb 2>/dev/null
      createdb -h 127.0.0.1 -U postgres benchdb
      echo "## delay $D ms each way, round $r: ${S:-defaults} ($(git log --oneline -1 | cut -c1-7)$([ -n "$(git status --short server)" ] && echo '+wip'))"
      env $S python bench/api_latency.py --database-url "$URL/benchdb" "$@" 2>&1 \
        | grep -v "^database\|autovacuum\|^clients"
    done
  done
  [ "$D" != 0 ] && kill $PROXY
done
