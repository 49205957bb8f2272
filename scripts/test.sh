#!/usr/bin/env bash
# The README's test command: fresh virtual environment, every test (Python and C++).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv-test}
rm -rf "$VENV"
python3.11 -m venv "$VENV" 2>/dev/null || python3 -m venv "$VENV"
"$VENV/bin/pip" install -q --upgrade pip
"$VENV/bin/pip" install -q -e ".[train,dev]"
"$VENV/bin/ruff" check .
# pytest exits 5 when it collects nothing: that is a failure here, not a pass.
"$VENV/bin/pytest" -q -p no:cacheprovider
