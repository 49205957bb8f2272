"""End-to-end accuracy of the shipped model on the committed sample clip (both must exist)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest
from asgapp.estimator import default_model_path

from asgpose import geometry
from tests.app_support import run_cli
from tests.conftest import committed_path

#: Mean absolute Euler error, degrees, that the shipped model must reach on its own renders.
#: The clip's poses are moderate; a model that meets the synthetic-val bar (2.5) is well under
#: this, while a ResNet-18 after one pass over 16k renders measured 9.2 (and fails).
MAX_MAE = 5.0


def _rows(path: Path) -> dict[int, list[dict[str, str]]]:
    by_frame: dict[int, list[dict[str, str]]] = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            by_frame.setdefault(int(r["frame"]), [])
            if r["face_id"]:
                by_frame[int(r["frame"])].append(r)
    return by_frame


def _iou(a: dict[str, str], b: dict[str, str]) -> float:
    ax, ay, aw, ah = (float(a[k]) for k in "xywh")
    bx, by, bw, bh = (float(b[k]) for k in "xywh")
    iw = max(0.0, min(ax + aw, bx + bw) - max(ax, bx))
    ih = max(0.0, min(ay + ah, by + bh) - max(ay, by))
    inter = iw * ih
    return inter / max(aw * ah + bw * bh - inter, 1e-9)


KEYS = ("r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22")


@pytest.mark.slow
def test_sample_clip_mae(tmp_path):
    # ASGPOSE_E2E_MODEL lets a candidate model be checked before it is shipped.
    if "ASGPOSE_E2E_MODEL" in os.environ:
        model = Path(os.environ["ASGPOSE_E2E_MODEL"])
        assert model.is_file(), f"ASGPOSE_E2E_MODEL={model} is not a file"
    else:
        model = default_model_path()
        assert model.is_file(), f"the shipped model is missing: {model}"
    clip = committed_path("samples", "synth_clip.mp4")
    truth_csv = committed_path("samples", "synth_clip.csv")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(clip), "--out", str(out), "--model", str(model), timeout=600)
    assert p.returncode == 0, p.stderr
    truth, pred = _rows(truth_csv), _rows(out)
    assert sorted(pred) == sorted(truth), "one row group per frame, every frame"
    pairs, ids = [], {}
    n_truth = sum(len(v) for v in truth.values())
    for f, faces in truth.items():
        # Greedy matching by box overlap: the clip holds two people.
        cand = sorted(((_iou(t, q), i, j) for i, t in enumerate(faces)
                       for j, q in enumerate(pred[f])), reverse=True)
        used_t, used_p = set(), set()
        for iou, i, j in cand:
            if iou < 0.3 or i in used_t or j in used_p:
                continue
            used_t.add(i)
            used_p.add(j)
            pairs.append((faces[i], pred[f][j]))
            ids.setdefault(faces[i]["face_id"], []).append(pred[f][j]["face_id"])
    assert len(pairs) >= 0.9 * n_truth, "each face must be found in 90 % of its frames"
    for gt_id, got in ids.items():
        top = max(set(got), key=got.count)
        assert got.count(top) >= 0.9 * len(got), f"face {gt_id} changed id: {got}"
    Rt = np.array([[float(t[k]) for k in KEYS] for t, _ in pairs]).reshape(-1, 3, 3)
    Rp = np.array([[float(q[k]) for k in KEYS] for _, q in pairs]).reshape(-1, 3, 3)
    m = geometry.pose_metrics(Rp, Rt)
    print("sample clip:", {k: round(v, 2) for k, v in m.items()})
    assert m["mae"] < MAX_MAE, m
