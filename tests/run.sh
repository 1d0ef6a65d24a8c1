#!/usr/bin/env bash
# Runs the test suites: `tests/run.sh` (all), `tests/run.sh cpp`, `tests/run.sh python`.
# Services the Python tests need (PostgreSQL, a Ray cluster on loopback) are
# started by their pytest fixtures through the scripts in tests/services/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
what="${1:-all}"
status=0
if [[ "$what" == all || "$what" == cpp ]]; then
  echo "== C++ unit tests (ctest) =="
  (cd build/workers && ctest --output-on-failure -j2 --timeout 900) || status=1
fi
if [[ "$what" == all || "$what" == python ]]; then
  echo "== Python, cross-language and end-to-end tests (pytest) =="
  .venv/bin/python -m pytest tests || status=1
fi
exit $status
