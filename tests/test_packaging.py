"""The distribution installs unique import names and the runtime stays torch-free."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = {"asgpose": "asgpose", "asgapp": "app", "asgexport": "export"}


def _declared_packages() -> set[str]:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    return set(cfg["tool"]["setuptools"]["packages"])


def _tree_packages() -> set[str]:
    found = set()
    for name, folder in ROOTS.items():
        base = REPO / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            found.add(".".join((name, *rel.parts)))
    return found


def test_every_package_folder_is_declared():
    missing = _tree_packages() - _declared_packages()
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"


@pytest.mark.slow
def test_wheel_has_no_generic_top_level_names(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path), str(REPO)],
        check=True,
    )
    (whl,) = tmp_path.glob("asgpose-*.whl")
    tops = {n.split("/")[0] for n in zipfile.ZipFile(whl).namelist()}
    tops = {t for t in tops if not t.endswith((".dist-info", ".data"))}
    assert tops == {"asgpose", "asgapp", "asgexport"}, tops


def test_runtime_imports_no_torch():
    mods = sorted(p.stem for p in (REPO / "app").glob("*.py") if p.stem != "__main__")
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module('asgapp' if m == '__init__' else 'asgapp.' + m)\n"
        "for m in ('asgpose.geometry', 'asgpose.crop', 'asgpose.preprocess', 'asgpose.lattice'):\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "    except ModuleNotFoundError:\n"
        "        pass\n"
        "bad = [m for m in sys.modules if m == 'torch' or m.startswith('torch.')]\n"
        "assert not bad, bad[:5]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
