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
.venv/bin/python -m pip install --quiet ".[ros,test]"
