#!/bin/bash
# grind_units.sh N TAG TREE : the instructions of N labels' units of work (units.py, under
# callgrind), with the service's code from the checkout TREE, on a fresh database of its own.
# /work/runs/env.sh sets the environment (the venv's PATH, PYTHONPATH) as the README says.
HERE=$(cd "$(dirname "$0")" && pwd)
source /work/runs/env.sh
N=$1; TAG=$2; T=$3; DB=units_$TAG
dropdb -h 127.0.0.1 -U postgres --if-exists $DB 2>/dev/null
createdb -h 127.0.0.1 -U postgres $DB
cd $T && CALLGRIND=1 PYTHONPATH=$T valgrind --tool=callgrind --instr-atstart=no \
  --callgrind-out-file=/tmp/cg.$TAG.out python $HERE/units.py \
  postgresql+psycopg://postgres@127.0.0.1:5432/$DB $N 2>&1 | grep -E "labels:|Collected" | tr '\n' ' '
echo " [$TAG $(git -C $T log --oneline -1 | cut -c1-7)$([ -n "$(git -C $T status --short server)" ] && echo '+wip')]"
