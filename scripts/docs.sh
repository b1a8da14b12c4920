#!/usr/bin/env bash
# Builds the documentation: installs the package with its docs extra into the venv (set up by
# scripts/setup.sh when it is missing), then builds the HTML (docs/_build/html/index.html) and runs
# the pages' doctests, both with warnings as errors. $PYTHON and $VENV as in setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
  bash scripts/setup.sh
fi
"$VENV/bin/python" -m pip install --quiet -e ".[docs]"
export MPLBACKEND=Agg
"$VENV/bin/python" -m sphinx -W --keep-going -q -b html docs docs/_build/html
"$VENV/bin/python" -m sphinx -W --keep-going -q -b doctest docs docs/_build/doctest
echo "docs: docs/_build/html/index.html (doctests passed)"
