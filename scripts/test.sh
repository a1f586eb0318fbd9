#!/usr/bin/env bash
# Sets up .venv, checks lint and formatting (ruff), and runs the whole test suite (CI runs exactly
# this via .ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/python -m pytest -q tests "$@"
