#!/usr/bin/env bash
# Target ablation: train the ASG-LDL target variants with one recipe, identical data, sample
# order, augmentation, seed and budget (configs/ablation_targets.yaml), evaluate each run's
# last.pt on the whole synthetic validation split and write a markdown table.
#
#   experiments/ablation_targets.sh [OUT]          (OUT default /tmp/ablation; never the repo)
#
# Environment: ASGPOSE_WORK (data roots, default /work/asgpose-work), VARIANTS (default
# "asg official sg asg_fixed"), NICE (default 10), EXTRA (more --set items, space separated,
# applied to every variant, e.g. EXTRA="train.epochs=1"). A variant whose eval.json exists is
# skipped, so a stopped script can be re-run; delete OUT/VARIANT to redo one.
set -euo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
WORK=${ASGPOSE_WORK:-/work/asgpose-work}
OUT=${1:-/tmp/ablation}
BIN=$REPO/.venv/bin
VARIANTS=${VARIANTS:-"asg official sg asg_fixed"}
NICE=${NICE:-10}
CFG=$REPO/configs/ablation_targets.yaml
VAL=$WORK/synth/val_s0_128
extra=()
for kv in ${EXTRA:-}; do extra+=(--set "$kv"); done

mkdir -p "$OUT"
cd "$WORK"
for v in $VARIANTS; do
  case $v in
    asg) sets=(--set model.target=asg --set model.adaptive=true) ;;
    official) sets=(--set model.target=official --set model.adaptive=true) ;;
    sg) sets=(--set model.target=sg --set model.adaptive=true) ;;
    # The config's adaptive: true would override the alias, hence the explicit false.
    asg_fixed) sets=(--set model.name=asg_fixed --set model.adaptive=false) ;;
    *) echo "unknown variant $v (asg | official | sg | asg_fixed)" >&2; exit 2 ;;
  esac
  run=$OUT/$v
  if [[ -f $run/eval.json ]]; then echo "$v: done already ($run/eval.json)"; continue; fi
  rm -rf "$run"
  echo "== $v: $(date -u +%H:%M:%S)"
  start=$(date +%s)
  nice -n "$NICE" "$BIN/asgpose" train --config "$CFG" --out "$run" "${sets[@]}" \
    ${extra[@]+"${extra[@]}"} --no-progress
  echo "$(( $(date +%s) - start ))" > "$run/train_seconds"
  nice -n "$NICE" "$BIN/asgpose" eval --data "$VAL" --format csv --model "$run/last.pt" \
    --json "$run/eval.json.tmp" --per-image "$run/per_image.csv" --threads 1 --no-progress
  nice -n "$NICE" "$BIN/python" "$REPO/experiments/ablation_targets_report.py" params \
    "$run/last.pt" --data "$VAL" --out "$run/params.json"
  mv "$run/eval.json.tmp" "$run/eval.json"
done
"$BIN/python" "$REPO/experiments/ablation_targets_report.py" table "$OUT" $VARIANTS | tee "$OUT/table.md"
