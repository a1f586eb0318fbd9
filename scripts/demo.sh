#!/usr/bin/env bash
# The main job on the embedded default: the committed reference checkpoint (checkpoints/README.md) and a
# generated recording from a seed it never trained on, exported to ONNX, validated against torch (tensors,
# detections, NDS/mAP per precision), run by the torch-free runtime with tracking, drawn, and ending in the
# per-stage latency breakdown. Everything lands in demo_out/ (override with OUT=...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-demo_out}
mkdir -p "$OUT"
BIN=.venv/bin
CKPT=checkpoints/tiny-synthetic.safetensors
$BIN/sparc-make-recording "$OUT/recording" --scenes 3 --frames 10 --seed 4242
$BIN/sparc-export "$CKPT" -o "$OUT/export" --validate-data "$OUT/recording" --force
$BIN/sparc-run "$OUT/export" --data "$OUT/recording" --version v1.0-mini --track \
  --out "$OUT/results.json" --latency "$OUT/latency.json" --trace "$OUT/trace.json" --render "$OUT/render"
