#!/usr/bin/env bash
# Sets up (scripts/setup.sh) and runs the main job: the paper's simulation, figures and report.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
bash scripts/setup.sh
"$VENV/bin/drake-ibvs" reproduce "$@"
