#!/usr/bin/env bash
# Does an auxiliary 2-D landmark head help the pose (issue 23, item 3)? Two arms of the same
# warm-started fine-tune (experiments/finetune_arm.sh), one with the head, compared on real
# validation only.
#
#   experiments/landmark_head_ab.sh WORK [WEIGHT [cal]]    WEIGHT: the head's loss weight (1)
#
# "cal" warm-starts with train.init_bn_calibration (the folded BatchNorms rebuilt from a batch
# of training images) and suffixes the arms' names with _cal. Arms: WORK/runs/lmab_base[_cal]
# (no head) and WORK/runs/lmab_lm_WEIGHT[_cal] (model.landmarks=21).
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=$1
WEIGHT=${2:-1}
suffix=""; cal=()
[[ ${3:-} == cal ]] && { suffix=_cal; cal=(train.init_bn_calibration=true); }
"$REPO/experiments/finetune_arm.sh" "$WORK" "lmab_lm_$WEIGHT$suffix" "${cal[@]}" \
  model.landmarks=21 "model.landmark_weight=$WEIGHT"
"$REPO/experiments/finetune_arm.sh" "$WORK" "lmab_base$suffix" "${cal[@]}"
"${ASGPOSE_PYTHON:-python}" "$REPO/experiments/runs_report.py" "$WORK/runs/lmab_base$suffix" \
  "$WORK/runs/lmab_lm_$WEIGHT$suffix"
