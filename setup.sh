#!/usr/bin/env bash
# One-step set-up on a fresh machine: Debian EGL libraries for headless rendering,
# a virtual environment in .venv, PyTorch 2.13.0 (the CPU build), fetchbench and its
# example plug-in estimator (examples/classical).
# The packages come at the exact versions of requirements.lock (what CI tested);
# `bash scripts/refresh_lock.sh` refreshes that file on purpose.
# Safe to run again: it only reinstalls when pyproject.toml or the lock changed.
set -euo pipefail
cd "$(dirname "$0")"

if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
  echo "setup: installing Mesa EGL (libegl1 libgl1-mesa-dri) for off-screen rendering" >&2
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libgl1-mesa-dri >/dev/null
fi

PYTHON="${PYTHON:-}"
if [ -z "$PYTHON" ]; then
  for candidate in python3.11 python3.12 python3.13 python3; do
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c \
        'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
      PYTHON="$candidate"; break
    fi
  done
fi
if [ -z "$PYTHON" ]; then
  echo "setup: fetchbench needs Python >= 3.11 (set PYTHON=/path/to/python3.11)" >&2
  exit 1
fi

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=".venv/.fetchbench-installed"
# The classical baseline (examples/classical) is installed as a plug-in from outside the
# package, so that `fetchbench estimators` lists it; its files are part of the stamp.
example_files="$(find examples/classical -name '*.py' -o -name pyproject.toml | sort)"
want="$(cat pyproject.toml requirements.lock $example_files | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  # torch first: 2.13.0 is the CPU build; a bare "torch" would pull a CUDA build.
  .venv/bin/python -m pip install --quiet "torch==2.13.0"
  .venv/bin/python -m pip install --quiet -r requirements.lock
  # fetchbench itself, from this tree; its dependencies are the lock's, installed above.
  .venv/bin/python -m pip install --quiet --no-deps -e ".[dev]"
  # The example plug-in, built with the venv's setuptools (no download): a regular install,
  # so that a copy installed elsewhere (tests/examples) is not shadowed by an editable hook.
  .venv/bin/python -m pip install --quiet --no-deps --no-build-isolation ./examples/classical
  .venv/bin/python -m pip check
  echo "$want" > "$stamp"
fi
