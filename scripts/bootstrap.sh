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
# The stamp holds one line per installed part ("base HASH", "ray HASH"): the main job (no extra) runs on
# an environment the tests set up with the ray extra without installing anything again.
base=$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
have() { [ -f "$stamp" ] && grep -qx "$1" "$stamp"; }
missing=()
have "base $base" && [ -x .venv/bin/aod ] || missing+=(base)
for extra in "$@"; do have "$extra $(sha256sum < "requirements-$extra.lock" | cut -d' ' -f1)" || missing+=("$extra"); done
[ ${#missing[@]} -eq 0 ] && exit 0
[ -x .venv/bin/python ] || "$PY" -m venv .venv
echo "bootstrap: installing the locked environment into .venv (first run takes a few minutes)" >&2
pip_install() { .venv/bin/python -m pip install --quiet --disable-pip-version-check "$@"; }
if [ "${missing[0]}" = base ]; then
  pip_install -r requirements.lock
  pip_install --no-deps --no-build-isolation -e .
  echo "base $base" > "$stamp"  # extras installed against another base are installed again
  missing=("$@")
fi
for extra in "${missing[@]}"; do
  pip_install -r "requirements-$extra.lock"
  echo "$extra $(sha256sum < "requirements-$extra.lock" | cut -d' ' -f1)" >> "$stamp"
done
