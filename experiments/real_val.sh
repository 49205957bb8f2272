# Sourced by the experiment scripts that read real validation (not run on its own):
#
#   source "$(dirname "${BASH_SOURCE[0]}")/real_val.sh"
#
# Sets REPO (the checkout), PY ($ASGPOSE_PYTHON, else python), AFLW (aflw-yaw-val beside the
# checkout, as ../shared/DATA.md places it) and MONITOR (the `--set` value that makes a training
# run monitor it every epoch; an empty list when the folder is absent). `need_real_val` stops
# the caller with exit 2 and one line when the folder is absent: such scripts only compare
# on real faces, so without them they have nothing to measure.
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PY=${ASGPOSE_PYTHON:-python}
AFLW=$REPO/../shared/data/aflw-yaw-val
MONITOR="data.monitor=[]"
[[ -d $AFLW ]] && MONITOR="data.monitor=[{format: aflw-yaw, root: $(cd "$AFLW" && pwd), name: aflw-yaw}]"

need_real_val() {
  [[ -d $AFLW ]] || { echo "error: needs $AFLW (real validation)" >&2; exit 2; }
}
