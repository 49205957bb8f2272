#!/usr/bin/env bash
# The new per-batch pipeline against the old per-sample one, same short recipe and samples.
#
#   experiments/pipeline_parity.sh WORK [SEEDS...]
#
# WORK holds synth/train_v4_128 (12,000 renders: asgpose synth --n 12000 --seed 0) and
# synth/val_v4_128 (1,000, --split val). Each run: configs/default_cpu.yaml with those roots,
# 4 epochs of 12,000 samples (warm-up 200 steps), the real-face monitor when ../shared has it.
# Runs go to WORK/runs/parity_{sample,batch}_sSEED; compare their metrics.jsonl's last lines
# (python experiments/runs_report.py WORK/runs/parity_*).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"  # REPO, PY, AFLW, MONITOR
WORK=$1; shift
SEEDS=${*:-0 1}
mon="data.monitor=[]"
[[ -d $AFLW ]] && for seed in $SEEDS; do
  for pipe in sample batch; do
    out=$WORK/runs/parity_${pipe}_s$seed
    [[ -f $out/metrics.jsonl ]] && [[ $(wc -l <"$out/metrics.jsonl") -ge 4 ]] && continue
    rm -rf "$out"
    "$PY" -m asgpose.cli train --config "$REPO/configs/default_cpu.yaml" --out "$out" --no-progress \
      --set "data.train=[{format: csv, root: $WORK/synth/train_v4_128}]" \
      --set "data.val={format: csv, root: $WORK/synth/val_v4_128}" \
      --set "$MONITOR" --set seed=$seed --set data.pipeline=$pipe \
      --set epochs=4 --set epoch_samples=12000 --set warmup_steps=200
  done
done
