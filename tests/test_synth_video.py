"""Synthetic video generator: the ground-truth CSV schema, smooth trajectories, the CLI."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from asgpose import geometry
from asgpose.synth import poses, video
from asgpose.synth.cli import register

SCHEMA = ("frame,time_s,face_id,x,y,w,h,det_score,yaw,pitch,roll,"
          "r00,r01,r02,r10,r11,r12,r20,r21,r22,confidence").split(",")
REPO = Path(__file__).resolve().parents[1]
SAMPLE_CLIP = REPO / "samples" / "synth_clip.mp4"


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    cv2.setNumThreads(1)
    out = tmp_path_factory.mktemp("video") / "clip.mp4"
    gt = video.make_video(out, seconds=1.0, fps=10, size=(320, 240), people=2, seed=3)
    return out, gt


def test_ground_truth_csv_has_the_app_schema_and_order(clip):
    out, gt = clip
    with open(gt, newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == SCHEMA == video.GT_FIELDS
        rows = list(reader)
    assert len(rows) == 10 * 2
    keys = [(int(r["frame"]), int(r["face_id"])) for r in rows]
    assert keys == sorted(keys) and {k[1] for k in keys} == {0, 1}
    for r in rows:
        assert float(r["det_score"]) == 1.0 and float(r["confidence"]) == 1.0
        assert float(r["time_s"]) == pytest.approx(int(r["frame"]) / 10)
        R = np.array([float(r[f"r{i}{j}"]) for i in range(3) for j in range(3)]).reshape(3, 3)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-5)
        p, y, ro = geometry.matrix_to_euler_deg(R)
        assert (float(r["yaw"]), float(r["pitch"]), float(r["roll"])) == pytest.approx(
            (y, p, ro), abs=1e-3)
        x, yy, w, h = (float(r[k]) for k in "xywh")
        assert 0 <= x and 0 <= yy and x + w <= 320 and yy + h <= 240 and w > 20 and h > 20


def test_video_file_has_every_frame(clip):
    out, _ = clip
    cap = cv2.VideoCapture(str(out))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        assert frame.shape == (240, 320, 3)
        n += 1
    assert n == 10
    assert sorted(p.name for p in out.parent.iterdir()) == ["clip.csv", "clip.mp4"]  # no temp


def test_a_failed_clip_leaves_no_file(tmp_path, monkeypatch):
    """The video is staged next to its target under the target's extension (cv2.VideoWriter
    picks the container by it) and removed when a frame fails; no CSV is written."""
    opened = []
    writer = cv2.VideoWriter

    def spy(path, *args):
        opened.append(Path(path))
        return writer(path, *args)

    def fail(*args, **kwargs):
        raise RuntimeError("frame failed")

    monkeypatch.setattr(video.cv2, "VideoWriter", spy)
    monkeypatch.setattr(video, "_render_frame", fail)
    with pytest.raises(RuntimeError, match="frame failed"):
        video.make_video(tmp_path / "v.mp4", seconds=0.2, fps=5, size=(32, 24))
    assert opened[0].parent == tmp_path and opened[0].name.startswith(".v.mp4.")
    assert opened[0].suffix == ".mp4"
    assert list(tmp_path.iterdir()) == []


def test_people_keep_their_side_of_the_frame(clip):
    _, gt = clip
    rows = video.read_ground_truth(gt)
    cx = {k: np.mean([r["x"] + r["w"] / 2 for r in rows if r["face_id"] == k]) for k in (0, 1)}
    assert cx[0] < 160 < cx[1]  # face_id 0 is the person on the left, for the whole clip


def test_trajectories_are_smooth():
    for seed in range(20):
        for fps in (10, 30):
            ang = poses.trajectory(8.0, fps, np.random.default_rng(seed))
            assert ang.shape == (8 * fps, 3)
            speed = poses.angular_speed_deg_s(ang, fps)
            assert speed.max() < 250.0, (seed, fps, speed.max())
            acc = np.abs(np.diff(ang, 2, axis=0)) * fps * fps
            assert acc.max() < 3000.0  # deg/s^2: no jumps in the velocity either
            assert np.abs(ang).max(axis=0).max() <= 90
    # ...and they move: a head in a driver's seat is not a statue.
    spans = [np.ptp(poses.trajectory(8.0, 10, np.random.default_rng(s))[:, 1]) for s in range(10)]
    assert np.median(spans) > 20


def test_ground_truth_poses_change_smoothly(clip):
    _, gt = clip
    rows = video.read_ground_truth(gt)
    for k in (0, 1):
        R = np.array([[[r[f"r{i}{j}"] for j in range(3)] for i in range(3)]
                      for r in rows if r["face_id"] == k])
        assert (geometry.geodesic_deg(R[:-1], R[1:]) * 10).max() < 250.0


def _app() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


def test_cli_reports_bad_input_in_one_line(tmp_path, monkeypatch):
    monkeypatch.delenv("ASGPOSE_ASSETS", raising=False)
    r = CliRunner().invoke(_app(), ["synth", "--n", "4", "--out", str(tmp_path / "d")])
    assert r.exit_code == 2 and "ASGPOSE_ASSETS" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(_app(), ["synth", "--n", "4", "--out", str(tmp_path / "d"),
                                    "--assets", str(tmp_path / "missing")])
    assert r.exit_code == 2 and "not found" in r.output
    r = CliRunner().invoke(_app(), ["synth-video", "--out", str(tmp_path / "v.mp4"),
                                    "--size", "640by480", "--procedural"])
    assert r.exit_code == 2 and "--size" in r.output


def test_cli_synth_writes_a_dataset(tmp_path):
    r = CliRunner().invoke(_app(), ["synth", "--n", "6", "--out", str(tmp_path / "d"), "--size",
                                    "32", "--procedural", "--shard-size", "4"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "d" / "shard_00001" / "labels.csv").is_file()
    assert len(list((tmp_path / "d").rglob("*.jpg"))) == 6


@pytest.mark.parametrize("flag, bad, good, key", [("--engine-version", "3", "4", "version"),
                                                   ("--pose-prior", "studio", "photo",
                                                    "pose_prior")])
def test_cli_synth_choice_flags(tmp_path, flag, bad, good, key):
    """An unknown choice is a one-line error (exit 2); a known one reaches the manifest."""
    import json

    r = CliRunner().invoke(_app(), ["synth", "--n", "2", "--out", str(tmp_path / "d"),
                                    "--procedural", flag, bad])
    assert r.exit_code == 2 and flag in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(_app(), ["synth", "--n", "2", "--out", str(tmp_path / "ok"), "--size",
                                    "32", "--procedural", flag, good])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "ok" / "manifest.json").read_text())[key] == good



def test_cli_synth_without_names_known_features(tmp_path):
    import json

    r = CliRunner().invoke(_app(), ["synth", "--n", "2", "--out", str(tmp_path / "d"),
                                    "--procedural", "--without", "headwear,hats"])
    assert r.exit_code == 2 and "--without" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(_app(), ["synth", "--n", "2", "--out", str(tmp_path / "ok"),
                                    "--size", "32", "--procedural",
                                    "--without", "headwear, background-light"])
    assert r.exit_code == 0, r.output
    man = json.loads((tmp_path / "ok" / "manifest.json").read_text())
    assert man["without"] == ["background-light", "headwear"]

def test_yunet_finds_the_faces_of_the_committed_sample_clip():
    if not SAMPLE_CLIP.exists():
        pytest.fail("samples/synth_clip.mp4 is committed to the repository but missing")
    from asgapp.detector import YuNet, iou_matrix

    det = YuNet(threads=1)
    rows = video.read_ground_truth(SAMPLE_CLIP.with_suffix(".csv"))
    cap = cv2.VideoCapture(str(SAMPLE_CLIP))
    found = total = 0
    f = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        truth = np.array([[r["x"], r["y"], r["x"] + r["w"], r["y"] + r["h"]]
                          for r in rows if r["frame"] == f])
        d = det.detect(frame)
        if len(d):
            found += int((iou_matrix(truth, d.boxes).max(axis=1) > 0.3).sum())
        total += len(truth)
        f += 1
    assert total == len(rows)
    assert found >= 0.8 * total, f"YuNet found {found} of {total} faces"


@pytest.mark.parametrize("per_pixel", [False, True])
def test_version9_videos_are_shadowed_with_the_same_labels(makehuman_dir, per_pixel):
    """VERSION 9 (and 11, per pixel) shadows clips as it does stills: the same people, poses
    and labels, and light only taken away (1 level of rounding), under the nose, brows and
    hair."""
    from asgpose.synth.engine import HeadSource

    src = HeadSource(str(makehuman_dir), version="9")
    heads = [src.get(0, video.VIDEO_TAG * 16, "test")]
    plan = video.plan_video(0.3, 10.0, (160, 120), 1, 0, heads)
    lighting = plan.lighting.to_lighting()
    for f in (0, 2):
        flat, flat_labels = video._render_frame(plan, f, lighting, 0.0, shadows=False)
        shaded, labels = video._render_frame(plan, f, lighting, 0.0, shadows=True,
                                             shadow_pixels=per_pixel)
        np.testing.assert_array_equal(labels[0][1], flat_labels[0][1])
        np.testing.assert_array_equal(labels[0][0], flat_labels[0][0])
        d = shaded.astype(int) - flat.astype(int)
        assert d.max() <= 1 and (d < -20).sum() > 20
