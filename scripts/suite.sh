#!/usr/bin/env bash
# The suite's two parts, on what the arguments select (paths, pytest options), for
# scripts/test.sh and scripts/stress.sh; the caller has set up .venv and the environment.
#
# First every test not marked `realtime`, on every core (pytest-xdist, one file per worker at
# a time; the tests that bring up ROS nodes, lockstep runs and the docs' blocks, one after
# another on one worker: test/conftest.py). Then, one at a time, the tests marked `realtime`
# (pytest.ini): they assert a wall-clock bound, and a second test beside them on a 2-core
# machine is a CPU hog. Both parts always run; the exit code is 0 only if both passed.
set -uo pipefail
cd "$(dirname "$0")/.."
rc=0
.venv/bin/pytest -n auto --dist loadgroup -m "not realtime" "$@" || rc=$?
.venv/bin/pytest -m realtime "$@" || rc=$?
exit "$rc"
