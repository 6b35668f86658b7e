#!/usr/bin/env bash
# The test suite, set up from scratch when needed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh ray
.venv/bin/ruff check aod_lerobot tests scripts benchmarks
# One worker per core (pytest-xdist); the tests that start a local Ray cluster share one worker (xdist_group).
exec .venv/bin/python -m pytest -n auto --dist loadgroup "$@"
