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
# The whole suite, in its two parts (scripts/suite.sh says which).
exec bash scripts/suite.sh test
