#!/usr/bin/env bash
# Sets up (scripts/setup.sh) and runs the test suite, in parallel over the machine's cores.
# Arguments go to pytest; $PYTHON and $VENV choose the interpreter and the venv (see setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
bash scripts/setup.sh
"$VENV/bin/python" -m pytest -n auto "$@"
