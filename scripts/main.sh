#!/usr/bin/env bash
# The main job on the embedded default: the synthetic split, its summary and its pictures.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/aod demo --out "${1:-runs/demo}"
