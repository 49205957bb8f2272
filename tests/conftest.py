"""Shared test fixtures. ``../shared`` (research-only data, CC0 assets) is optional; the
files the repository commits (models, the sample clip) are not."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ASGPOSE_SHARED", REPO.parent / "shared"))


def shared_path(*parts: str) -> Path:
    """Path under ../shared, or skip the test with the reason when it is absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs {p} (../shared data pack is absent)")
    return p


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
