#!/usr/bin/env bash
# Sets up (scripts/setup.sh) and runs the main job: the paper's simulation, figures and report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/drake-ibvs reproduce "$@"
