#!/usr/bin/env bash
# Tests from a fresh clone: set up .venv, then run the whole suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# DDS stays on loopback in every test; each ROS test picks its own ROS_DOMAIN_ID on top of this.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-43}
export MPLBACKEND=Agg
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# the documentation site (docs/): warnings are errors, so a broken reference fails the run
.venv/bin/sphinx-build -E -W --keep-going -q -b html docs docs/_build/html
# `pytest` (not `python -m pytest`) keeps the work tree off sys.path: the tests import the
# installed package, as users do. Arguments: run what they select, as plain pytest would.
if [ "$#" -gt 0 ]; then
  exec .venv/bin/pytest "$@"
fi
# The whole suite in two parts: the offline tests (test/control, test/sim) on every core
# (pytest-xdist, one file per worker at a time); then, one at a time, everything else (the ROS
# stack and the docs' blocks): those start real processes and keep wall-clock deadlines, and a
# second test beside them on a 2-core machine is a CPU hog. Both parts always run.
rc=0
.venv/bin/pytest -n auto --dist loadfile test/control test/sim || rc=$?
.venv/bin/pytest test --ignore=test/control --ignore=test/sim || rc=$?
exit "$rc"
