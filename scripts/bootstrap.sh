#!/usr/bin/env bash
# Creates .venv and installs the locked stack plus this package, only when something changed.
# `bootstrap.sh ray` also installs the ray extra (requirements-ray.lock), which the test suite uses.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for cand in python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python3.12" /usr/bin/python3.12; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then PY=$cand; break; fi
  done
fi
[ -n "$PY" ] || { echo "bootstrap: Python 3.12 is required (set PYTHON=/path/to/python3.12)" >&2; exit 1; }
stamp=.venv/.aod-installed
locks=(requirements.lock)
for extra in "$@"; do locks+=("requirements-$extra.lock"); done
want=$(cat "${locks[@]}" pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x .venv/bin/aod ]; then exit 0; fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
echo "bootstrap: installing the locked environment into .venv (first run takes a few minutes)" >&2
for lock in "${locks[@]}"; do .venv/bin/python -m pip install --quiet --disable-pip-version-check -r "$lock"; done
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
echo "$want" > "$stamp"
