#!/usr/bin/env bash
# Sets up .venv, checks lint and formatting (ruff), and runs the whole test suite (CI runs exactly
# this via .ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/python -m pytest -q --durations=15 tests "$@"  # the 15 slowest tests, to keep the suite in its 15 minutes
