"""Shared test fixtures. ``../shared`` (research-only data, CC0 assets) is optional; the
files the repository commits (models, the sample clip) are not."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ASGPOSE_SHARED", REPO.parent / "shared"))


_SYNTH_CACHE: list[str] = []


def pytest_configure(config):
    # The renderer's prepared textures and parsed meshes go to a folder of this run, not the
    # user's ~/.cache (asgpose.synth.diskcache); worker processes inherit it.
    if "ASGPOSE_SYNTH_CACHE" not in os.environ:
        import tempfile

        _SYNTH_CACHE.append(tempfile.mkdtemp(prefix="asgpose-synth-cache-"))
        os.environ["ASGPOSE_SYNTH_CACHE"] = _SYNTH_CACHE[0]


def pytest_unconfigure(config):
    import shutil

    for d in _SYNTH_CACHE:
        shutil.rmtree(d, ignore_errors=True)


def load_script(path: Path) -> ModuleType:
    """Import a tool that is a file, not a package module (``scripts/``, ``cpp/tests/``)."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    # Registered first: dataclasses look their module up while the file executes.
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def shared_path(*parts: str) -> Path:
    """Path under ../shared, or skip the test with the reason when it is absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs {p} (../shared data pack is absent)")
    return p


#: Import names of the ``[train]`` extra's distributions (``pyproject.toml``; the names that
#: differ from the distribution's: pyyaml -> yaml, scikit-image -> skimage).
#: ``tests/test_packaging.py`` checks this against the extra.
TRAIN_IMPORTS = frozenset({"torch", "torchvision", "onnx", "scipy", "numba", "yaml", "skimage",
                           "tqdm"})


class _Module(pytest.Module):
    """A test module that imports a ``[train]`` package is skipped, with the reason, where that
    package is absent (the runtime-only install ``scripts/test.sh`` tests on newer Pythons);
    any other import error still fails the collection."""

    def _getobj(self):
        try:
            return super()._getobj()
        except pytest.Collector.CollectError as e:
            cause = e.__cause__
            if (isinstance(cause, ModuleNotFoundError)
                    and (cause.name or "").split(".")[0] in TRAIN_IMPORTS):
                raise pytest.skip.Exception(
                    f"{self.path.name} needs {cause.name}, of the [train] extra (not "
                    f"installed here: pip install -e '.[train]')",
                    allow_module_level=True) from None
            raise


def _missing_train_package(text: str) -> str | None:
    """The ``[train]`` package that ``text`` (a failure's report) says is missing, if it truly
    is absent here; None otherwise (so with every extra installed nothing is ever skipped)."""
    import importlib.util
    import re

    for name in re.findall(r"No module named '([\w.]+)'", text):
        top = name.split(".")[0]
        if top in TRAIN_IMPORTS and importlib.util.find_spec(top) is None:
            return top
    return None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """A test that fails because a ``[train]`` package is absent (imported inside the test, or
    by a command it runs) is reported as skipped, with the reason, like :class:`_Module`."""
    rep = yield
    if rep.failed and call.excinfo is not None:
        missing = _missing_train_package(rep.longreprtext)
        if missing is not None:
            rep.outcome = "skipped"
            rep.longrepr = (str(item.path), (item.location[1] or 0) + 1,
                            f"Skipped: {item.name} needs {missing}, of the [train] extra (not "
                            f"installed here: pip install -e '.[train]')")
    return rep


def pytest_pycollect_makemodule(module_path: Path, parent: pytest.Collector):
    """Test modules collect through :class:`_Module` (``__init__.py`` files as pytest does)."""
    if module_path.name == "__init__.py":
        return None
    return _Module.from_parent(parent, path=module_path)


def committed_path(*parts: str) -> Path:
    """A file the repository commits (``app/models/*.onnx``, ``samples/synth_clip.*``): its
    absence is a broken checkout or installation, so the test fails rather than skips."""
    p = REPO.joinpath(*parts)
    if not p.exists():
        pytest.fail(f"{p.relative_to(REPO)} is committed to the repository but missing")
    return p


@pytest.fixture(scope="session")
def makehuman_dir() -> Path:
    return shared_path("assets", "makehuman")


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return shared_path("data", "pose-fixtures")


@pytest.fixture(scope="session")
def model(tmp_path_factory) -> Path:
    """A tiny random-weight pose model with the real model's contract (tests.app_support);
    test modules that need another model define their own ``model``."""
    from tests.app_support import make_standin_model

    return make_standin_model(tmp_path_factory.mktemp("model") / "standin.onnx")


@pytest.fixture(scope="session")
def noise_video(tmp_path_factory) -> Path:
    """20 frames of 160x120 noise (no face) as an .avi."""
    import numpy as np

    from tests.app_support import write_video

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (120, 160, 3), dtype=np.uint8) for _ in range(20)]
    return write_video(tmp_path_factory.mktemp("clip") / "clip.avi", frames)
