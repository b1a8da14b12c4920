#!/usr/bin/env bash
# Sets up (scripts/setup.sh) and runs the test suite, in parallel over the machine's cores.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -n auto "$@"
