"""The runtime's promise, at run time: every asgapp module, and every asgpose module the module
map opens to it (``any``), imports without loading torch."""

from __future__ import annotations

import subprocess
import sys

from tests._imports import REPO, module_map, modules


def test_no_runtime_module_loads_torch():
    rules = module_map()
    mods = sorted(m for m in modules() if m.split(".")[0] == "asgapp" or rules[m].anyone)
    assert {"asgapp", "asgapp.cli", "asgapp.detector", "asgapp.estimator", "asgapp.sinks",
            "asgpose.geometry", "asgpose.crop", "asgpose.preprocess", "asgpose.atomic"} <= set(mods)
    # A module that fails to import fails the test: nothing is skipped.
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n"
            "    importlib.import_module(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'torchvision'))\n"
            "assert not bad, bad[:5]\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
