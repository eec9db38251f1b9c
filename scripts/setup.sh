#!/usr/bin/env bash
# Create (or reuse) .venv and install the project into it (non-editable, so the ament resource
# markers and config files in data_files are installed too). Usage: source or run; idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# setuptools copies into build/lib and never deletes there: a module moved or removed since the
# last install would otherwise be installed again from it
rm -rf build/lib build/bdist.*
.venv/bin/python -m pip install --quiet ".[ros,test,cluster,tune,docs]"
# The real `ros2` CLI and `ros2 launch` (not on PyPI), when this machine has them as wheels
# (../shared/ros2-tools beside the checkout, or the folder EHS_ROS2_TOOLS names);
# test/ros/test_ros2_cli.py drives the stack with them, and skips with the reason when absent.
# On a full ROS install they come from the distro.
for tools in "${EHS_ROS2_TOOLS:-}" ../shared/ros2-tools; do
  if [ -n "$tools" ] && [ -f "$tools/install.sh" ]; then
    if [ ! -x .venv/bin/ros2 ]; then bash "$tools/install.sh" .venv/bin/python; fi
    break
  fi
done
