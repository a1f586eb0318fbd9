#!/usr/bin/env bash
# Creates .venv (if missing) with the CPU torch wheel, the package (export + dev extras) and the
# official nuscenes-devkit (tests only; installed --no-deps because it pins numpy<2).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: a bare "torch" requirement would pull a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[export,dev]"
.venv/bin/python -m pip install -q --no-deps "nuscenes-devkit==1.2.0"
