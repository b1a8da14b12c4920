#!/usr/bin/env bash
# Sets up (scripts/setup.sh) and runs the tests, in parallel over the machine's cores.
# Two tiers: by default the fast one (`pytest -m "not slow"`, under 2 minutes on a quiet 2-core
# machine: what to run while developing); TESTS=all runs every test (CI: `.ci/run` sets it, and so
# does the CI variable most CI services set). Arguments go to pytest; $PYTHON and $VENV choose the
# interpreter and the venv (see setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
if [ -z "${TESTS:-}" ]; then
  case "${CI:-}" in
    "" | 0 | false) TESTS=fast ;;
    *) TESTS=all ;;
  esac
fi
case "$TESTS" in
  fast) TIER=(-m "not slow") ;;
  all) TIER=() ;;
  *) echo "scripts/test.sh: TESTS must be fast or all, not '$TESTS'" >&2; exit 2 ;;
esac
bash scripts/setup.sh
echo "== tests: the $TESTS tier"
"$VENV/bin/python" -m pytest -n auto "${TIER[@]}" "$@"
