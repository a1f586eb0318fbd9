#!/usr/bin/env bash
# The main job on the embedded default: a seeded Tiny checkpoint and a generated recording, exported to ONNX,
# validated against torch, run by the torch-free runtime, ending in the per-stage latency breakdown.
# Everything lands in demo_out/ (override with OUT=...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-demo_out}
mkdir -p "$OUT"
BIN=.venv/bin
$BIN/sparc-init --variant tiny --seed 0 -o "$OUT/tiny.pt"
$BIN/sparc-make-recording "$OUT/recording" --scenes 2 --frames 6 --seed 0
$BIN/sparc-export "$OUT/tiny.pt" -o "$OUT/export" --validate-data "$OUT/recording"
$BIN/sparc-run "$OUT/export" --data "$OUT/recording" --version v1.0-mini \
  --out "$OUT/results.json" --latency "$OUT/latency.json" --trace "$OUT/trace.json"
