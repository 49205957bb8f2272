#!/usr/bin/env bash
# The README's test command: system packages for the C++ client, a fresh virtual
# environment, then every test (Python, and C++ through CTest driven by pytest); then the
# suite again on each newer CPython found (python3.12 ... on PATH or in pyenv), in a
# runtime-only install (no torch: the tests that need the [train] extra skip, saying so).
# Any failure on any version fails the script; the last lines say which versions ran.
#
# Environment: VENV (the main environment, default .venv-test), NEWER_PYTHONS (the versions
# looked for after the main run, default "3.12 3.13 3.14"; empty: none).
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
"$VENV/bin/pip" install -q -e ".[train,dev,ray,parquet]"
"$VENV/bin/ruff" check .
# The C++ client: build, CTest (its own tests and the Python parity test), the installed
# package consumed through find_package. pytest below reuses this build.
ASGPOSE_PYTHON="$PWD/$VENV/bin/python" bash scripts/build_cpp.sh
# pytest exits 5 when it collects nothing: with set -e that fails the run too.
"$VENV/bin/pytest" -q -p no:cacheprovider -rs
ran=("$("$VENV/bin/python" -c 'import platform; print(platform.python_version())') (every extra)")

# An interpreter for version $1 that runs (a pyenv shim of a version pyenv has not selected
# is on PATH but fails), or nothing.
find_python() {
  local cand
  for cand in "python$1" "${PYENV_ROOT:-$HOME/.pyenv}"/versions/"$1".*/bin/"python$1"; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys' >/dev/null 2>&1; then
      command -v "$cand"
      return
    fi
  done
}

# Newer CPythons: the runtime-only install (the package and its runtime dependencies) plus
# what the tests themselves use: pytest (dev), onnx (the tests build their stand-in pose
# models with it), packaging, and setuptools and wheel (the wheel is built without build
# isolation). Not torch: for these versions it is not on this machine's disk, and from PyPI
# it is a multi-gigabyte download (torch and its CUDA wheels) each run; training is tested on
# the main run's Python. ASGPOSE_RUNTIME_ONLY tells tests/test_packaging.py to check that
# torch really is absent.
for v in ${NEWER_PYTHONS-3.12 3.13 3.14}; do
  py=$(find_python "$v")
  if [ -z "$py" ]; then
    echo "test.sh: no python$v here; skipped"
    continue
  fi
  venv="$VENV-$v"
  echo "test.sh: the suite on $("$py" --version 2>&1) ($py), runtime-only install"
  rm -rf "$venv"
  "$py" -m venv "$venv"
  "$venv/bin/pip" install -q --upgrade pip
  "$venv/bin/pip" install -q -e ".[dev]" onnx packaging "setuptools>=68" wheel
  ASGPOSE_RUNTIME_ONLY=1 "$venv/bin/pytest" -q -p no:cacheprovider -rs
  ran+=("$("$venv/bin/python" -c 'import platform; print(platform.python_version())') (runtime only)")
done
summary=$(printf '%s, ' "${ran[@]}")
echo "test.sh: every test passed on Python ${summary%, }"
