#!/usr/bin/env bash
# Creates a venv and installs drake-ibvs with its test tools, editable. The interpreter is $PYTHON
# (default python3; Python 3.10 or newer), the venv folder $VENV (default .venv), so that CI can set
# up a second one (for example PYTHON=python3.12 VENV=.venv312 for the newest Drake).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
VENV="${VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet -e ".[test]"
