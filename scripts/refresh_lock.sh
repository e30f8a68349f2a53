#!/usr/bin/env bash
# Refreshes requirements.lock, the exact versions setup.sh and CI install.
#
# It resolves pyproject.toml's ranges afresh in a throw-away venv (PyTorch 2.13.0, the CPU
# build, first; then fetchbench with its dev tools) and freezes the result. Run it on
# purpose, when a dependency should move; then run the tests and commit the new lock
# together with what it changed:
#
#     bash scripts/refresh_lock.sh && bash .ci/run
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3.11}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install --quiet --upgrade pip
"$tmp/venv/bin/python" -m pip install --quiet "torch==2.13.0"
"$tmp/venv/bin/python" -m pip install --quiet ".[dev]"
{
  echo "# Exact versions that setup.sh and CI install (Python 3.11, Linux x86_64)."
  echo "# Regenerate on purpose with: bash scripts/refresh_lock.sh"
  # fetchbench itself is installed from the working tree; torch's +cpu local label is
  # dropped so that the pin also matches the CPU build of other indexes.
  "$tmp/venv/bin/python" -m pip freeze --exclude-editable | grep -v '^fetchbench' \
    | sed -E 's/^torch==([0-9.]+)\+cpu$/torch==\1/'
} > requirements.lock
echo "wrote requirements.lock ($(grep -c '==' requirements.lock) pinned packages)"
