#!/usr/bin/env bash
# One arm of a warm-started fine-tune A/B (issue 23, item 3): the shipped file fine-tuned on
# the 100,000 VERSION 8 renders of recipe v12 for 2 epochs, with the arm's overrides, and
# the real-face monitor logging yaw and the peer's pitch offset every epoch.
#
#   experiments/finetune_arm.sh WORK NAME [KEY=VALUE ...]      -> WORK/runs/NAME
#
# Data: WORK/synth/train_v8p_128 (asgpose synth --n 100000 --seed 0: the images of recipe
# v12's train_v8_128, with points.npy) and WORK/synth/val_v8p_128 (--n 2000 --split val).
# DATA_TAG=v9p takes WORK/synth/train_v9p_128 and val_v9p_128 instead (the same samples
# rendered with --engine-version 9). INIT=FILE.onnx warm-starts from another file than the
# shipped one.
# Recipe: configs/recipe_v12_cpu.yaml, train.init_from the shipped ONNX, 2 epochs of 100,000,
# seed 0 unless an override says otherwise, packed pipeline (one pack for every arm).
# Compare arms with python experiments/runs_report.py WORK/runs/NAME... . Resumable: a
# finished arm is skipped, an interrupted one goes on from its last.pt.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"  # REPO, PY, AFLW, MONITOR
WORK=$1; NAME=$2; shift 2
need_real_val
out=$WORK/runs/$NAME
if [[ -f $out/metrics.jsonl ]] && [[ $(wc -l <"$out/metrics.jsonl") -ge 2 ]]; then
  echo "$out: finished"; exit 0
fi
if [[ -f $out/last.pt ]]; then
  exec "$PY" -m asgpose.cli train --resume --out "$out" --no-progress
fi
tag=${DATA_TAG:-v8p}
args=(--set "data.train=[{format: csv, root: $WORK/synth/train_${tag}_128}]"
      --set "data.val={format: csv, root: $WORK/synth/val_${tag}_128}"
      --set "$MONITOR"
      --set seed=0 --set data.pipeline=batch
      --set "data.pack_dir=$WORK/synth/train_${tag}_128/packed"
      --set epochs=2 --set epoch_samples=100000
      --set "train.init_from=${INIT:-$REPO/app/models/asgpose_default.onnx}")
for kv in "$@"; do args+=(--set "$kv"); done
exec "$PY" -m asgpose.cli train --config "$REPO/configs/recipe_v12_cpu.yaml" --out "$out" \
  --no-progress "${args[@]}"
