#!/usr/bin/env bash
# Short-recipe checkpoints read as the runtimes run a shipped file (issue 22's bar).
#
#   experiments/runtime_decode_ab.sh OUT RUN [RUN...]
#
# The short recipe's monitor (experiments/renders_ab.sh) reads each checkpoint as the raw
# network: decode temperature 1, no flip averaging. The shipped file decodes at T 0.1 with
# flip averaging (docs/EXPERIMENTS.md, session 7), and issue 23's bars are read "as the
# runtimes run the file". So each RUN's best.pt (the weight average, selected on synthetic
# val) is exported twice, as `asgpose export` writes a file to ship, and both files are read
# on aflw-yaw-val by `asgpose eval` (the runtime's estimator):
#
#   OUT/NAME/t1.json      T 1, no flip (the monitor's reading, re-measured through ONNX)
#   OUT/NAME/t0.1f.json   T 0.1, flip averaging (the shipped decode)
#
# NAME is the RUN folder's name; a finished pair is skipped on a rerun. Report:
#   python experiments/runtime_decode_report.py OUT
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"  # REPO, PY, AFLW, MONITOR
OUT=$1; shift
need_real_val
mkdir -p "$OUT"
for run in "$@"; do
  name=$(basename "$run")
  [[ -f $run/best.pt ]] || { echo "error: no best.pt in $run" >&2; exit 2; }
  d=$OUT/$name; mkdir -p "$d"
  for arm in t1 t0.1f; do
    [[ -f $d/$arm.json ]] && continue
    if [[ $arm == t1 ]]; then exp=(--temperature 1 --no-flip-average)
    else exp=(--temperature 0.1 --flip-average); fi
    "$PY" -m asgpose.cli export "$run/best.pt" --out "$d/$arm.onnx" --data-license CC0-1.0 \
      "${exp[@]}" >/dev/null
    "$PY" -m asgpose.cli eval --format aflw-yaw --data "$AFLW" --model "$d/$arm.onnx" \
      --per-image "$d/$arm.csv" --json "$d/$arm.json.tmp" --no-progress >/dev/null
    mv "$d/$arm.json.tmp" "$d/$arm.json"
    rm -f "$d/$arm.onnx"
    echo "$name $arm done"
  done
done
