"""Every asgapp module imports without torch (the runtime's promise)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_no_asgapp_module_imports_torch():
    mods = sorted(p.stem for p in (REPO / "app").glob("*.py") if p.stem != "__init__")
    assert {"cli", "detector", "estimator", "pipeline", "sources", "tracker", "smoothing",
            "sinks", "annotate", "plot", "errors"} <= set(mods)
    code = ("import importlib, sys\n"
            "import asgapp\n"
            f"for m in {mods!r}:\n"
            "    importlib.import_module('asgapp.' + m)\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n"
            "assert not any(m.startswith('torch.') for m in sys.modules)\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
