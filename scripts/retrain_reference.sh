#!/usr/bin/env bash
# The reference retrained on the randomised generator, resumable across sessions and machines:
#   bash scripts/retrain_reference.sh            make the missing data chunks, then start or resume training
#   DATA=/big/disk WORK=/big/train bash scripts/retrain_reference.sh
# Data: CHUNKS chunks of 10 scenes x 20 keyframes (+1 val scene), seeds 201.. (odd: textured, even: flat
# colours), random layouts, full domain randomisation, keyframe images only; the same seed gives the same
# bytes, so a fresh machine regenerates exactly the chunks an earlier one trained on. A chunk is used once
# its READY file exists. Held-out sets (never trained on): HELD_FLAT seed 5252, HELD_TEX seed 5151,
# 10 scenes x 20 frames each. Training: a fine-tune of checkpoints/tiny-synthetic.safetensors with the
# recipe's defaults (checkpoints/README.md, "Training recipe"), whole-radar dropout raised to 0.25 so the
# cameras must detect on their own; the train state is written every 25 steps to WORK and `--resume`d
# when present (stop the run at any time: kill -STOP / -CONT pause it around timing work).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
DATA=${DATA:-$REPO/retrain_out/data}
WORK=${WORK:-$REPO/retrain_out/train}
CHUNKS=${CHUNKS:-20}        # 20 x 200 = 4000 training keyframes
STEPS=${STEPS:-2000}        # the cosine schedule's length; --resume applies a new value
BIN=$REPO/.venv/bin
[ -x "$BIN/sparc-train" ] || bash scripts/setup.sh
mkdir -p "$DATA" "$WORK"

chunk() {  # chunk SEED: one training recording, textured for odd seeds, flat colours for even ones
  local seed=$1 dir style
  if ((seed % 2)); then dir=$DATA/C$seed-tex style=(--train); else dir=$DATA/C$seed-flat style=(--style flat --layout random); fi
  [ -f "$dir/READY" ] && return 0
  rm -rf "$dir"
  "$BIN/sparc-make-recording" "$dir" "${style[@]}" --no-camera-sweeps --scenes 10 --val-scenes 1 \
    --frames 20 --seed "$seed" > "$dir.log" 2>&1 && touch "$dir/READY"
}

held() {  # held NAME SEED STYLE...: a held-out set
  local dir=$DATA/$1 seed=$2
  shift 2
  [ -f "$dir/READY" ] && return 0
  rm -rf "$dir"
  "$BIN/sparc-make-recording" "$dir" "$@" --scenes 10 --frames 20 --seed "$seed" > "$dir.log" 2>&1 && touch "$dir/READY"
}

for ((i = 0; i < CHUNKS; i++)); do chunk $((201 + i)); done
held HELD_FLAT 5252 --style flat --layout random
held HELD_TEX 5151 --train

mapfile -t ROOTS < <(ls -d "$DATA"/C*/READY | xargs -n1 dirname | sort -t- -k2,2r -k1,1)  # textured first: its val split
RESUME=()
[ -f "$WORK/tiny-r4.pt.trainstate.pt" ] && RESUME=(--resume)
cd "$WORK"
OMP_WAIT_POLICY=PASSIVE exec "$BIN/sparc-train" --variant tiny --data "${ROOTS[@]}" --version v1.0-mini \
  --split synthetic_train --val-split synthetic_val --out "$WORK/tiny-r4.pt" \
  --init "$REPO/checkpoints/tiny-synthetic.safetensors" --steps "$STEPS" --lr 1e-4 --warmup-steps 100 \
  --code-weights 2,2,1,1,1,1,1,1,0.2,0.2 --precision fp32 --threads 2 --checkpoint-every 25 --seed 0 \
  --train-bn --backbone-lr-mult 1.0 --drop-radar 0.25 --no-progress "${RESUME[@]}"
