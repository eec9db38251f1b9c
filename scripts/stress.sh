#!/usr/bin/env bash
# Stress harness: the suite (or part of it) and N lockstep runs checked for complete logs, all
# while a CPU hog occupies one core (started and stopped here, by PID). Prints the timings.
#
#   bash scripts/stress.sh                 # test/ros under the hog, then 20 lockstep runs
#   RUNS=5 SUITE=all bash scripts/stress.sh -x   # the whole suite; extra args go to pytest
#   SUITE=none bash scripts/stress.sh      # only the 20 lockstep runs
#
# Each lockstep run is `ehs up --mode sim --law ofnbsmc --duration 2`; its run.mcap is read with
# rosbags (scripts/check_lockstep_log.py) and must hold every tick the plant ran.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-44}
export MPLBACKEND=Agg
RUNS=${RUNS:-20}
SUITE=${SUITE:-ros}
out=$(mktemp -d)
python3 -c 'while True: pass' &
hog=$!
trap 'kill "$hog" 2>/dev/null || true; rm -rf "$out"' EXIT
echo "CPU hog on one core: PID $hog"
.venv/bin/python bench/bench_core.py --baseline-only 2>/dev/null || true

t0=$(date +%s)
if [ "$SUITE" = all ]; then paths=(test); else paths=(test/ros); fi
suite_rc=0
if [ "$SUITE" != none ]; then  # the two parts of scripts/test.sh
  bash scripts/suite.sh "${paths[@]}" "$@" || suite_rc=$?
fi
t1=$(date +%s)

complete=0
for i in $(seq 1 "$RUNS"); do
  .venv/bin/ehs up --mode sim --law ofnbsmc --duration 2 --no-plots --quiet --out "$out/run$i"
  if .venv/bin/python scripts/check_lockstep_log.py "$out/run$i"; then
    complete=$((complete + 1))
  fi
done
t2=$(date +%s)

kill "$hog"
echo "stress: suite (${SUITE}) exit ${suite_rc} in $((t1 - t0)) s; lockstep logs complete in" \
  "${complete} of ${RUNS} runs ($((t2 - t1)) s); CPU hog on one core throughout"
[ "$suite_rc" -eq 0 ] && [ "$complete" -eq "$RUNS" ]
