#!/usr/bin/env bash
# The paper's ResNet-18 against resnet18_half on one training-time budget, with the fast loop
# (issue 23, item 2). Both start from random weights (no backbone has a warm source for the
# other) on the same 100,000 VERSION 8 renders, the recipe v12 loop (packed batch pipeline,
# bf16 where the CPU has it) with a cold start's lr (default_cpu.yaml: 1.5e-3, 500 warm-up
# steps, cosine to 1 %).
#
#   experiments/backbone_budget.sh WORK [HALF_SAMPLES R18_SAMPLES]
#
# The budget is a sample count per backbone, not a clock: the two loops' rates come from one
# interleaved idle measurement (scripts/bench_train_step.py --pipeline batch, see
# docs/EXPERIMENTS.md), so work beside the runs slows both without biasing them.
# Defaults: 400,000 samples for resnet18_half (4 epochs of 100,000) and 184,000 for resnet18
# (2 epochs of 92,000): the loop-rate ratio 260 / 119 = 2.18 measured on an AMD EPYC.
# Runs: WORK/runs/budget_half, WORK/runs/budget_r18 (resumable, finished ones skipped).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"  # REPO, PY, AFLW, MONITOR
WORK=$1
need_real_val
arm() {  # NAME BACKBONE EPOCHS EPOCH_SAMPLES
  local out=$WORK/runs/$1
  if [[ -f $out/metrics.jsonl ]] && [[ $(wc -l <"$out/metrics.jsonl") -ge $3 ]]; then
    echo "$out: finished"; return 0
  fi
  if [[ -f $out/last.pt ]]; then
    "$PY" -m asgpose.cli train --resume --out "$out" --no-progress; return
  fi
  "$PY" -m asgpose.cli train --config "$REPO/configs/recipe_v12_cpu.yaml" --out "$out" \
    --no-progress \
    --set "data.train=[{format: csv, root: $WORK/synth/train_v8p_128}]" \
    --set "data.val={format: csv, root: $WORK/synth/val_v8p_128}" \
    --set "$MONITOR" \
    --set seed=0 --set data.pipeline=batch \
    --set "data.pack_dir=$WORK/synth/train_v8p_128/packed" \
    --set "model.backbone=$2" --set "epochs=$3" --set "epoch_samples=$4" \
    --set train.lr=0.0015 --set train.warmup_steps=500
}
arm budget_half resnet18_half 4 100000
arm budget_r18 resnet18 2 92000
"$PY" "$REPO/experiments/runs_report.py" "$WORK/runs/budget_half" "$WORK/runs/budget_r18"
