#!/usr/bin/env bash
# The README's main command: a runtime-only virtual environment (no torch), then the
# shipped default model on the committed synthetic sample clip.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv-app}
if [ ! -x "$VENV/bin/asgapp" ]; then
  python3.11 -m venv "$VENV" 2>/dev/null || python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
  "$VENV/bin/pip" install -q .
else
  # An environment from an older checkout would run that checkout's package (and model).
  "$VENV/bin/pip" install -q --no-deps --force-reinstall .
fi
mkdir -p out
"$VENV/bin/asgapp" video samples/synth_clip.mp4 --out out/poses.csv --annotate out/annotated.mp4
"$VENV/bin/asgapp" plot out/poses.csv --out out/poses.png
echo "wrote out/poses.csv, out/annotated.mp4, out/poses.png"
