#!/usr/bin/env bash
# The test suite, set up from scratch when needed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh ray
.venv/bin/ruff check aod_lerobot tests scripts benchmarks
exec .venv/bin/python -m pytest "$@"
