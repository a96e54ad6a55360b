#!/usr/bin/env bash
# Creates .venv (once) and installs mjpbench with its dependencies.
# torch is installed only when the venv has none, as the CPU build torch==2.13.0,
# so a GPU user who put their own torch build in the venv keeps it.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  .venv/bin/pip install --quiet "torch==2.13.0"
fi
.venv/bin/pip install --quiet -e ".[dev]"
