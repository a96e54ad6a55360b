#!/usr/bin/env bash
# Sets up (if needed) and runs the whole test suite, one pytest worker per core (pytest-xdist).
# A test file stays in one worker (--dist loadfile), so its module-scoped fixtures (trained tiny
# models, scene folders) are built once; each worker runs one torch thread (tests/conftest.py).
# MJPBENCH_TEST_WORKERS overrides the worker count (0 runs everything in this process).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/python -m pytest -n "${MJPBENCH_TEST_WORKERS:-auto}" --dist loadfile "$@"
