#!/usr/bin/env bash
# The same short recipe trained on two render sets (issue 22's evidence): compare them on real
# validation only (aflw-yaw-val yaw by bin, pitch and roll against the peer file).
#
#   experiments/renders_ab.sh WORK TAG [TAG...]      e.g. WORK v4 v5
#
# For each TAG: WORK/synth/train_TAG_128 (12,000 renders: asgpose synth --n 12000 --seed 0
# [--engine-version N]) and WORK/synth/val_TAG_128 (1,000, --split val). Recipe: as
# experiments/pipeline_parity.sh (configs/default_cpu.yaml, 4 epochs of 12,000, warm-up 200,
# seed 0, packed pipeline), into WORK/runs/ab_TAG. The real-face monitor logs yaw and the
# peer's pitch offset every epoch; the last epoch's figures are the comparison
# (python experiments/runs_report.py WORK/runs/ab_*).
#
# SEEDS="0 1 2" repeats each arm with other training seeds (same renders), into
# WORK/runs/ab_TAG_sN for seed N > 0: one seed's pitch median moved by 5 degrees between
# epochs (docs/EXPERIMENTS.md, session 9), so a difference between arms is read against the
# spread between seeds.
#
# EPOCHS=8 trains each arm for 8 epochs of the same 12,000 renders instead of 4 (the same
# warm-up; the cosine spans the longer run), into WORK/runs/ab_TAG_e8[_sN]: the 4-epoch
# recipe reads real pitch at about half scale (EXPERIMENTS.md, session 17), which a longer
# run should show.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"  # REPO, PY, AFLW, MONITOR
WORK=$1; shift
need_real_val
EPOCHS=${EPOCHS:-4}
for seed in ${SEEDS:-0}; do
for tag in "$@"; do
  out=$WORK/runs/ab_$tag
  [[ $EPOCHS != 4 ]] && out=${out}_e$EPOCHS
  [[ $seed != 0 ]] && out=${out}_s$seed
  [[ -f $out/metrics.jsonl ]] && [[ $(wc -l <"$out/metrics.jsonl") -ge $EPOCHS ]] && continue
  rm -rf "$out"
  "$PY" -m asgpose.cli train --config "$REPO/configs/default_cpu.yaml" --out "$out" --no-progress \
    --set "data.train=[{format: csv, root: $WORK/synth/train_${tag}_128}]" \
    --set "data.val={format: csv, root: $WORK/synth/val_${tag}_128}" \
    --set "$MONITOR" --set seed="$seed" --set data.pipeline=batch \
    --set epochs="$EPOCHS" --set epoch_samples=12000 --set warmup_steps=200
done
done
