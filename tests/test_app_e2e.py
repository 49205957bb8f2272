"""End-to-end accuracy on the rendered sample clip; needs the shipped model (skips until then)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from asgapp.estimator import default_model_path

from asgpose import geometry
from tests.app_support import run_cli

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "samples" / "synth_clip.mp4"
TRUTH = REPO / "samples" / "synth_clip.csv"
#: Mean absolute Euler error, degrees, that the shipped model must reach on its own renders.
MAX_MAE = 10.0


@pytest.mark.slow
def test_sample_clip_mae(tmp_path):
    if not default_model_path().is_file():
        pytest.skip("no shipped model yet (asgapp/models/asgpose_default.onnx)")
    if not (CLIP.is_file() and TRUTH.is_file()):
        pytest.skip("samples/synth_clip.mp4 + .csv not there yet")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(CLIP), "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    with open(TRUTH, newline="") as fh:
        truth = {int(r["frame"]): r for r in csv.DictReader(fh)}
    with open(out, newline="") as fh:
        pred = [r for r in csv.DictReader(fh) if r["face_id"]]
    first = {}
    for r in pred:
        first.setdefault(int(r["frame"]), r)
    common = sorted(set(first) & set(truth))
    assert len(common) >= 0.9 * len(truth), "the face must be found in 90 % of the frames"
    keys = [k for k in ("r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22")]
    if all(k in next(iter(truth.values())) for k in keys):
        Rt = np.array([[float(truth[f][k]) for k in keys] for f in common]).reshape(-1, 3, 3)
    else:
        Rt = geometry.euler_deg_to_matrix(np.array(
            [[float(truth[f][k]) for k in ("pitch", "yaw", "roll")] for f in common]))
    Rp = np.array([[float(first[f][k]) for k in keys] for f in common]).reshape(-1, 3, 3)
    m = geometry.pose_metrics(Rp, Rt)
    assert m["mae"] < MAX_MAE, m
