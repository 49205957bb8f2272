#!/usr/bin/env bash
# The README's test command: system packages for the C++ client, a fresh virtual
# environment, then every test (Python, and C++ through CTest driven by pytest).
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian's OpenCV 4.6 + Eigen for the C++ client, and python3-opencv so tests can check
# what Debian's OpenCV DNN sees. Installed only when missing.
need=()
for pkg in libopencv-dev libeigen3-dev cmake g++ python3-opencv; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

VENV=${VENV:-.venv-test}
rm -rf "$VENV"
python3.11 -m venv "$VENV" 2>/dev/null || python3 -m venv "$VENV"
"$VENV/bin/pip" install -q --upgrade pip
"$VENV/bin/pip" install -q -e ".[train,dev]"
"$VENV/bin/ruff" check .
# The C++ client: build, CTest (its own tests and the Python parity test), the installed
# package consumed through find_package. pytest below reuses this build.
ASGPOSE_PYTHON="$PWD/$VENV/bin/python" bash scripts/build_cpp.sh
# pytest exits 5 when it collects nothing: with set -e that fails the run too.
"$VENV/bin/pytest" -q -p no:cacheprovider -rs
