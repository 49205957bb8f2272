#!/usr/bin/env bash
# Rendering and training on the same 2 cores: beside each other, or one after the other?
#
#   experiments/render_beside_training.sh RENDERS [N_RENDER]
#
# RENDERS: asgpose synth output (for the training loop's batches). Measures, on an otherwise
# idle machine: (a) the training loop alone (bench_train_step.py, resnet18_half:128, amp auto,
# packed pipeline), (b) `asgpose synth --n N_RENDER --workers 2` alone, (c) both at once.
# Prints img/s of each; "ahead" wins when a/1 + b/1 in sequence beats c in parallel, i.e.
# when (train_c / train_a) + (synth_c / synth_b) < 1.
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
RENDERS=$1; N=${2:-3000}
PY=${ASGPOSE_PYTHON:-python}
ASSETS=${ASGPOSE_ASSETS:-$REPO/../shared/assets/makehuman}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
train() { "$PY" "$REPO/scripts/bench_train_step.py" --data "$RENDERS" --cases resnet18_half:128 \
  --precision auto --steps "${1:-30}" 2>/dev/null | tail -n 1 | awk -F'|' '{print $4}'; }
synth() { local t0 t1; t0=$(date +%s.%N)
  "$PY" -m asgpose.cli synth --n "$N" --out "$tmp/$1" --size 128 --workers 2 --seed 7 \
    --assets "$ASSETS" >/dev/null 2>&1
  t1=$(date +%s.%N); echo "$N / ($t1 - $t0)" | bc -l | xargs printf '%.0f'; }
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2)"
echo "training loop alone: $(train "${STEPS:-30}") img/s"
echo "synth alone: $(synth a) img/s"
synth b >"$tmp/synth_c" & pid=$!
sleep 5  # synth's workers started
echo "training loop beside synth: $(train "${STEPS:-30}") img/s"
wait $pid
echo "synth beside training: $(cat "$tmp/synth_c") img/s (training ran during part of it)"
