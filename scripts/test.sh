#!/usr/bin/env bash
# Sets up .venv, checks lint and formatting (ruff), and runs the whole test suite (CI runs exactly
# this via .ci/run).
#   bash scripts/test.sh          the full suite (under 15 minutes on 2 cores)
#   bash scripts/test.sh --fast   the unit tests that are neither slow nor heavy (under 2 minutes on
#                                 2 cores), for the edit-test loop; the full suite stays what CI runs
# Further arguments go to pytest (e.g. a test path or -k EXPR).
set -euo pipefail
cd "$(dirname "$0")/.."
select=()
if [[ ${1:-} == --fast ]]; then
  shift
  select=(-m "unit and not slow and not heavy")
fi
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# --durations: the 15 slowest tests, to keep the suite in its budget; --cpu-durations: the same in CPU
# seconds, which a shared machine's load does not inflate (tests/conftest.py)
.venv/bin/python -m pytest -q --durations=15 --cpu-durations=15 "${select[@]}" tests "$@"
