#!/usr/bin/env bash
# Configure, build and test the C++ client (cpp/) with Debian's OpenCV 4.6 and Eigen 3.4:
#   apt-get install -y libopencv-dev libeigen3-dev cmake g++
# Usage: scripts/build_cpp.sh [--no-test] [--sanitize] [--no-install-check]
#   --no-test           build only (tests/test_cpp_parity.py calls this when no build exists)
#   --sanitize          AddressSanitizer + UBSan build in cpp/build-asan, then ctest
#   --no-install-check  skip installing into the build tree and building examples/ against it
# Environment: BUILD_DIR (default cpp/build), JOBS (default 2), ASGPOSE_PYTHON (the Python
# with numpy/onnx/asgapp the parity test runs under; default .venv/bin/python).
set -euo pipefail
cd "$(dirname "$0")/.."
TEST=1 SANITIZE=OFF INSTALL_CHECK=1
for a in "$@"; do
  case "$a" in
    --no-test) TEST=0 ;;
    --sanitize) SANITIZE=ON ;;
    --no-install-check) INSTALL_CHECK=0 ;;
    *) echo "build_cpp.sh: unknown option $a" >&2; exit 2 ;;
  esac
done
if [ "$SANITIZE" = ON ]; then BUILD_DIR=${BUILD_DIR:-cpp/build-asan}; TYPE=RelWithDebInfo
else BUILD_DIR=${BUILD_DIR:-cpp/build}; TYPE=Release; fi
JOBS=${JOBS:-2}
PY=${ASGPOSE_PYTHON:-$PWD/.venv/bin/python}
cmake -S cpp -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE="$TYPE" -DASGPOSE_SANITIZE="$SANITIZE" \
  -DASGPOSE_PYTHON="$PY"
cmake --build "$BUILD_DIR" -j "$JOBS"
if [ "$TEST" = 1 ]; then
  if [ "$SANITIZE" = ON ]; then
    # LeakSanitizer reports OpenCV's and FFmpeg's process-lifetime allocations; the Python
    # interpreter the parity test starts is not instrumented.
    export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=0:abort_on_error=1}
    export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
  fi
  (cd "$BUILD_DIR" && ctest --output-on-failure)
fi
if [ "$INSTALL_CHECK" = 1 ] && [ "$SANITIZE" = OFF ]; then
  # The package as another project sees it: install, then build examples/ with find_package.
  rm -rf "$BUILD_DIR/install" "$BUILD_DIR/example"
  cmake --install "$BUILD_DIR" --prefix "$PWD/$BUILD_DIR/install" >/dev/null
  cmake -S cpp/examples -B "$BUILD_DIR/example" -DCMAKE_PREFIX_PATH="$PWD/$BUILD_DIR/install" >/dev/null
  cmake --build "$BUILD_DIR/example" -j "$JOBS" >/dev/null
  set +e; "$BUILD_DIR/example/capture_loop" >/dev/null 2>&1; rc=$?; set -e
  [ "$rc" = 2 ] || { echo "build_cpp.sh: installed example did not run (rc $rc)" >&2; exit 1; }
  echo "build_cpp.sh: installed package OK (find_package(asgpose) example built)"
fi
