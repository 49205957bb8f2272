#!/usr/bin/env bash
# Does an auxiliary 2-D landmark head help the pose (issue 23, item 3)? Two arms of the same
# warm-started fine-tune, one with the head, compared on real validation only.
#
#   experiments/landmark_head_ab.sh WORK [WEIGHT [cal]]    WEIGHT: the head's loss weight (1)
#
# "cal" warm-starts with train.init_bn_calibration (the folded BatchNorms rebuilt from a batch
# of training images) and suffixes the arms' names with _cal.
#
# Data: WORK/synth/train_v8p_128 (asgpose synth --n 100000 --seed 0: engine VERSION 8, the
# same images as recipe v12's train_v8_128, now with points.npy) and WORK/synth/val_v8p_128
# (--n 2000 --split val). Recipe: configs/recipe_v12_cpu.yaml warm-started from the shipped
# ONNX, 2 epochs of 100,000, seed 0, packed pipeline (one pack for both arms). Arms:
# WORK/runs/lmab_base (no head) and WORK/runs/lmab_lm_WEIGHT (model.landmarks=21). The
# real-face monitor logs yaw and the peer's pitch offset every epoch; compare the last epochs
# with python experiments/runs_report.py WORK/runs/lmab_*. Resumable: a finished arm is
# skipped, an interrupted one goes on from its last.pt.
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=$1
WEIGHT=${2:-1}
CAL=${3:-}
suffix=""; cal=()
[[ $CAL == cal ]] && { suffix=_cal; cal=(--set train.init_bn_calibration=true); }
PY=${ASGPOSE_PYTHON:-python}
AFLW=$REPO/../shared/data/aflw-yaw-val
[[ -d $AFLW ]] || { echo "error: needs $AFLW (real validation)" >&2; exit 2; }
mon="data.monitor=[{format: aflw-yaw, root: $(cd "$AFLW" && pwd), name: aflw-yaw}]"
common=(--set "data.train=[{format: csv, root: $WORK/synth/train_v8p_128}]"
        --set "data.val={format: csv, root: $WORK/synth/val_v8p_128}"
        --set "$mon" --set seed=0 --set data.pipeline=batch
        --set "data.pack_dir=$WORK/synth/train_v8p_128/packed"
        --set epochs=2 --set epoch_samples=100000
        --set "train.init_from=$REPO/app/models/asgpose_default.onnx")
for arm in "lm_$WEIGHT" base; do
  out=$WORK/runs/lmab_$arm$suffix
  [[ -f $out/metrics.jsonl ]] && [[ $(wc -l <"$out/metrics.jsonl") -ge 2 ]] && continue
  extra=()
  [[ $arm == lm_* ]] && extra=(--set model.landmarks=21 --set "model.landmark_weight=$WEIGHT")
  if [[ -f $out/last.pt ]]; then
    "$PY" -m asgpose.cli train --resume --out "$out" --no-progress
  else
    "$PY" -m asgpose.cli train --config "$REPO/configs/recipe_v12_cpu.yaml" --out "$out" \
      --no-progress "${common[@]}" "${cal[@]}" "${extra[@]}"
  fi
done
"$PY" "$REPO/experiments/runs_report.py" "$WORK/runs/lmab_base$suffix" \
  "$WORK/runs/lmab_lm_$WEIGHT$suffix"
