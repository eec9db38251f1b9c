#!/usr/bin/env bash
# Main job from a fresh clone: set up .venv, then reproduce the paper's Tables 4-5 and Figures 3-10
# into results/paper (report.md, tables.json, figures/, runs/). Extra arguments go to `ehs reproduce`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42}
.venv/bin/ehs reproduce --out results/paper "$@"
