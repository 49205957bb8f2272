"""The distribution installs unique import names (the runtime's torch-free imports:
test_app_imports.py)."""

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


def _project() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def test_runtime_installs_on_current_pythons():
    """No upper bound on Python: the runtime's dependencies have wheels for 3.12 and 3.13
    (shown by a 3.12 venv running tests/test_api.py, issue 17)."""
    from packaging.specifiers import SpecifierSet

    spec = SpecifierSet(_project()["requires-python"])
    assert all(v in spec for v in ("3.11", "3.12", "3.13", "3.14"))
    assert "3.10" not in spec


def test_runtime_dependencies_are_what_the_runtime_imports():
    """The runtime draws its progress bar with rich (typer's own dependency): no tqdm."""
    from packaging.requirements import Requirement

    from tests._imports import imports

    deps = {Requirement(d).name for d in _project()["dependencies"]}
    assert deps == {"numpy", "opencv-python-headless", "onnxruntime", "typer", "rich"}
    dist = {"numpy": "numpy", "cv2": "opencv-python-headless", "onnxruntime": "onnxruntime",
            "typer": "typer", "rich": "rich"}
    #: The runtime's optional extras: imported only inside the functions that need them, so
    #: the runtime without the extra never imports them.
    extras = {"ray": "ray", "pyarrow": "parquet"}
    optional = _project()["optional-dependencies"]
    for module, extra in extras.items():
        assert any(Requirement(d).name == module for d in optional[extra]), (module, extra)
    stdlib = set(sys.stdlib_module_names)
    found = [i for i in imports() if i.importer.split(".")[0] == "asgapp"
             and i.target.split(".")[0] not in ("asgapp", "asgpose")
             and i.target not in stdlib and i.target != "__future__"]
    assert {i.target for i in found} <= set(dist) | set(extras)
    # Every runtime module imports without loading an extra (a TYPE_CHECKING import is fine).
    mods = sorted({i.importer for i in found if i.target in extras})
    code = (f"import importlib, sys\nfor m in {mods!r}: importlib.import_module(m)\n"
            f"print(sorted(set(sys.modules) & {set(extras)!r}))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=REPO, check=True)
    assert p.stdout.strip() == "[]", f"{mods} load an extra on import: {p.stdout}"


def test_training_commands_name_the_extra_they_need(tmp_path):
    """A runtime-only install has no torch: `asgpose train` says which extra to install."""
    code = ("import sys; sys.modules['torch'] = None\n"  # what an absent torch looks like
            f"sys.argv = ['asgpose', 'train', '--out', {str(tmp_path / 'run')!r}]\n"
            "from asgpose.cli import app; app()\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip() == ("error: this command needs the training extra (torch is not "
                                "installed): pip install 'asgpose[train]'")


def test_the_runtime_install_has_no_torch():
    """Neither the runtime's dependencies nor anything they pull in is torch; where
    ``scripts/test.sh`` made a runtime-only environment (``ASGPOSE_RUNTIME_ONLY``), torch is
    really absent from it."""
    import importlib.util
    import os
    from importlib.metadata import PackageNotFoundError, requires

    from packaging.requirements import Requirement

    torchy = {"torch", "torchvision"}
    declared = {Requirement(d).name for d in _project()["dependencies"]}
    assert not declared & torchy
    try:
        installed = [Requirement(r) for r in requires("asgpose") or []]
    except PackageNotFoundError:
        pytest.skip("asgpose is not installed here (run from a source tree)")
    # Requirements without an extra marker are what `pip install asgpose` brings.
    runtime = {r.name for r in installed if r.marker is None}
    assert runtime == declared and not runtime & torchy
    if os.environ.get("ASGPOSE_RUNTIME_ONLY"):
        assert importlib.util.find_spec("torch") is None, "torch in a runtime-only install"


def test_conftest_knows_the_train_extra():
    """``tests/conftest.py`` skips a test module that imports a [train] package which is
    absent; its list of import names must cover the extra."""
    from packaging.requirements import Requirement

    from tests.conftest import TRAIN_IMPORTS

    import_name = {"pyyaml": "yaml", "scikit-image": "skimage"}
    train = {Requirement(d).name for d in _project()["optional-dependencies"]["train"]}
    assert {import_name.get(n, n) for n in train} == set(TRAIN_IMPORTS)
