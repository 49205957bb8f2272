#!/usr/bin/env bash
# Whole-process speed of `asgpose synth` at several commits, interleaved (issue 22's bar: 3,000
# images at 128 px on 2 workers, start-up included). Each commit runs from a worktree of its
# own with this checkout's Python; numba's kernels and the texture cache are warmed first,
# untimed, so every round measures a warm machine. Run on an idle machine.
#
#   scripts/bench_synth_checkouts.sh [-r ROUNDS] [-n N] [-v ENGINE_VERSION] REV [REV...]
#
# e.g. scripts/bench_synth_checkouts.sh -r 3 e3d70e9 HEAD    (needs $ASGPOSE_ASSETS)
# Prints one line per round and commit: images/s = N / wall seconds, and the CPU model.
set -euo pipefail
ROUNDS=3 N=3000 VERSION=""
while getopts "r:n:v:" o; do
  case $o in r) ROUNDS=$OPTARG ;; n) N=$OPTARG ;; v) VERSION=$OPTARG ;; *) exit 2 ;; esac
done
shift $((OPTIND - 1))
[[ $# -ge 1 ]] || { echo "usage: $0 [-r ROUNDS] [-n N] [-v VERSION] REV [REV...]" >&2; exit 2; }
[[ -n ${ASGPOSE_ASSETS:-} ]] || { echo "error: set ASGPOSE_ASSETS (the MakeHuman assets)" >&2; exit 2; }
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PY=${ASGPOSE_PYTHON:-python}
TMP=$(mktemp -d)
trap 'for d in "$TMP"/wt_*; do git -C "$REPO" worktree remove --force "$d" 2>/dev/null || true; done; rm -rf "$TMP"' EXIT
flags=(--size 128 --workers 2)
[[ -n $VERSION ]] && flags+=(--engine-version "$VERSION")
revs=("$@")
for i in "${!revs[@]}"; do
  git -C "$REPO" worktree add -q --detach "$TMP/wt_$i" "${revs[$i]}"
  (cd "$TMP/wt_$i" && PYTHONPATH=$PWD "$PY" -m asgpose.cli synth --n 300 "${flags[@]}" \
     --out "$TMP/warm_$i" >/dev/null 2>&1)  # numba compiles, textures prepared: untimed
done
echo "CPU: $(lscpu | sed -n 's/^Model name: *//p'); $N images, ${flags[*]}"
for r in $(seq 1 "$ROUNDS"); do
  for i in "${!revs[@]}"; do
    rm -rf "$TMP/out"
    t0=$(date +%s.%N)
    (cd "$TMP/wt_$i" && PYTHONPATH=$PWD "$PY" -m asgpose.cli synth --n "$N" "${flags[@]}" \
       --out "$TMP/out" >/dev/null 2>&1)
    t1=$(date +%s.%N)
    "$PY" -c "print(f'round $r  ${revs[$i]}: {$N / ($t1 - $t0):.1f} images/s')"
  done
done
