"""The Python API (``asgapp.estimate``, ``asgapp.open_video``, ``HeadPose``, ``Tracker``): the
README's example runs, and the API gives the numbers the command writes."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

import asgapp
import cv2
import numpy as np
import pytest
from asgapp.camera import head_position_pnp, ray_rotation
from asgapp.errors import AppError, ExitCode

from asgpose import geometry
from tests.app_support import make_standin_model, run_cli
from tests.conftest import REPO, committed_path

CLIP = "samples/synth_clip.mp4"


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_standin_model(tmp_path_factory.mktemp("model") / "standin.onnx")


@pytest.fixture(scope="module")
def head_pose(model) -> asgapp.HeadPose:
    return asgapp.HeadPose(model, threads=1)


def readme_example() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "README's Python API section has no python block"
    return blocks[0]


def test_readme_example_runs():
    """The README's example, as a user would paste it, on the committed clip and model."""
    committed_path("samples", "synth_clip.mp4")
    committed_path("app", "models", "asgpose_default.onnx")
    p = subprocess.run([sys.executable, "-c", readme_example()], capture_output=True, text=True,
                       timeout=600, cwd=REPO)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    faces = [x for x in lines if " face " in x and " m away" in x]
    assert len(faces) == 160, lines[-3:]  # 80 frames, two people (samples/README.md)
    assert faces[0].startswith(" 0.00 s face 1: yaw")
    assert lines[-1].startswith("2 faces; the first one's nose is at")


def _csv(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _fields(face: asgapp.Face, t: float) -> dict[str, str]:
    """A face as the CSV formats it (docs/PIPELINE.md §7)."""
    out = {"time_s": f"{t:.4f}", "x": f"{face.x:.2f}", "y": f"{face.y:.2f}",
           "w": f"{face.w:.2f}", "h": f"{face.h:.2f}", "det_score": f"{face.score:.4f}",
           "yaw": f"{face.yaw:.3f}", "pitch": f"{face.pitch:.3f}", "roll": f"{face.roll:.3f}",
           "confidence": f"{face.confidence:.4f}"}
    for i in range(3):
        for j in range(3):
            out[f"r{i}{j}"] = f"{face.R[i, j]:.6f}"
    for k, name in enumerate(("reye", "leye", "nose", "rmouth", "lmouth")):
        out[f"{name}_x"] = f"{face.landmarks[k, 0]:.2f}"
        out[f"{name}_y"] = f"{face.landmarks[k, 1]:.2f}"
    for k, a in enumerate("xyz"):
        out[f"pos_{a}"] = f"{face.position[k]:.4f}"
    return out


def _api_rows(frames) -> list[dict[str, str]]:
    rows = []
    for fr in frames:
        for face in fr:
            rows.append({"frame": str(fr.index), "face_id": str(face.face_id),
                         **_fields(face, fr.time_s)})
    return rows


def _cli_rows(path: Path) -> list[dict[str, str]]:
    return [{k: r[k] for k in ("frame", "face_id", *_fields_keys())} for r in _csv(path)
            if r["face_id"]]


def _fields_keys() -> list[str]:
    from asgapp.sinks import COLUMNS

    return [c for c in COLUMNS if c not in ("frame", "face_id")]


def test_open_video_gives_the_commands_csv(model, head_pose, tmp_path):
    out = tmp_path / "p.csv"
    p = run_cli("video", CLIP, "--out", str(out), "--model", str(model), "--threads", "1",
                "--smooth", "--every", "2", cwd=REPO)
    assert p.returncode == 0, p.stderr
    with head_pose.open_video(REPO / CLIP, smooth=True, every=2) as video:
        assert video.fps == 10.0
        api = _api_rows(video)
    cli = _cli_rows(out)
    assert len(cli) == 160
    assert api == cli


def test_tracker_gives_the_commands_csv(model, head_pose, tmp_path):
    """Frames decoded by the caller, their times passed in: the same rows as the command."""
    out = tmp_path / "p.csv"
    p = run_cli("video", CLIP, "--out", str(out), "--model", str(model), "--threads", "1",
                "--smooth", cwd=REPO)
    assert p.returncode == 0, p.stderr
    tracker = head_pose.tracker(smooth=True, fps=10.0)
    cap = cv2.VideoCapture(str(REPO / CLIP))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(tracker.track(img, t=cap.get(cv2.CAP_PROP_POS_MSEC) / 1000))
    assert _api_rows(frames) == _cli_rows(out)
    assert frames[0].image is not None and frames[0].draw().shape == frames[0].image.shape
    tracker.reset()
    assert [f.face_id for f in tracker.track(frames[5].image)] == [1, 2]
    assert [f.face_id for f in tracker(frames[6].image)] == [1, 2]  # callable, as track


def test_estimate_gives_the_image_commands_rows(model, head_pose, tmp_path):
    ok, img = cv2.VideoCapture(str(REPO / CLIP)).read()
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), img)
    out = tmp_path / "img.csv"
    p = run_cli("image", str(still), "--out", str(out), "--model", str(model), "--threads", "1")
    assert p.returncode == 0, p.stderr
    rows = _csv(out)
    for faces in (head_pose.estimate(img), head_pose(still), asgapp.estimate(
            still, model=model, threads=1)):
        assert len(faces) == len(rows) == 2
        assert all(f.face_id is None for f in faces)
        # One image through the tracker numbers its faces in detection order: the same order.
        for f, r in zip(faces, rows, strict=True):
            assert _fields(f, 0.0) == {k: r[k] for k in _fields_keys()}


def test_face_fields_are_consistent(head_pose):
    ok, img = cv2.VideoCapture(str(REPO / CLIP)).read()
    face = head_pose.estimate(img)[0]
    pitch, yaw, roll = geometry.matrix_to_euler_deg(face.R)
    assert face.angles == (face.yaw, face.pitch, face.roll)
    assert (face.yaw, face.pitch, face.roll) == pytest.approx((yaw, pitch, roll))
    assert np.allclose(face.R @ face.R.T, np.eye(3), atol=1e-9)
    T = face.transform
    assert T.shape == (4, 4) and np.array_equal(T[3], [0, 0, 0, 1])
    assert np.allclose(T[:3, :3], ray_rotation(face.position)[0] @
                       geometry.to_camera_orientation(face.R))
    assert np.array_equal(T[:3, 3], face.position) and face.position[2] > 0
    assert face.position_pnp.shape == (3,) and np.isfinite(face.position_pnp).all()
    np.testing.assert_array_equal(face.landmark("nose"), face.landmarks[2])
    x0, y0, x1, y1 = face.box
    assert (face.x, face.y, face.w, face.h) == (x0, y0, x1 - x0, y1 - y0)
    # The eyes and the nose lie inside the box, the subject's right eye on the image's left.
    for name in ("reye", "leye", "nose"):
        px, py = face.landmark(name)
        assert x0 < px < x1 and y0 < py < y1, name
    assert face.landmark("reye")[0] < face.landmark("leye")[0]
    with pytest.raises(KeyError):
        face.landmark("chin")


def test_head_position_known_answer(model):
    """On the sample clip the renderer's camera and head centres are known: with the true focal
    length, the depth is within 13 % on every face (median 3.5 %; calibration in
    asgapp.camera)."""
    pytest.importorskip("asgpose.synth.video", reason="needs the synthetic data modules")
    from asgpose.synth.video import plan_video

    plan = plan_video(8.0, 10.0, (640, 480), 2, 21)  # samples/README.md's command
    f = plan.camera.fx
    hp = asgapp.HeadPose(model, threads=1, focal_px=f, max_faces=2)
    depth, side = [], []
    with hp.open_video(REPO / CLIP) as video:
        for fr in video:
            for face in fr:
                c = np.array([p.centre[fr.index] for p in plan.people])
                u = f * c[:, 0] / c[:, 2] + plan.camera.cx
                k = int(np.argmin(np.abs(u - (face.box[0] + face.box[2]) / 2)))
                depth.append(face.position[2] / c[k, 2] - 1)
                side.append(np.linalg.norm(face.position[:2] - c[k, :2]))
    assert len(depth) == 160
    assert np.median(np.abs(depth)) < 0.05 and np.max(np.abs(depth)) < 0.13
    assert np.median(side) < 0.04  # metres: the box centre is the face, not the head centre
    # The default field of view (60 deg; this camera has 55) scales every distance.
    ok, img = cv2.VideoCapture(str(REPO / CLIP)).read()
    wide = asgapp.HeadPose(model, threads=1).estimate(img)
    known = hp.estimate(img)
    ratio = [a.position[2] / b.position[2] for a, b in zip(wide, known, strict=True)]
    assert ratio == pytest.approx([asgapp.HeadPose(model).focal(640) / f] * 2)


def test_camera_orientation_looks_along_the_ray():
    """A face that a crop shows frontal (R = I) off the axis faces the camera: its back axis
    (Q's third column) is the ray from the camera to it; on the axis Q is D R^T D."""
    def face(position: list[float]) -> asgapp.Face:
        return asgapp.Face(box=np.zeros(4), score=1.0, yaw=0.0, pitch=0.0, roll=0.0,
                           R=np.eye(3), confidence=1.0, landmarks=np.zeros((5, 2)),
                           position=np.array(position))

    t = np.array([0.4, -0.1, 0.8])
    np.testing.assert_allclose(face(list(t)).camera_orientation[:, 2], t / np.linalg.norm(t),
                               atol=1e-12)
    np.testing.assert_allclose(face([0, 0, 2.0]).camera_orientation, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(face([np.nan] * 3).camera_orientation, np.eye(3))


@pytest.mark.slow
def test_pnp_position_known_answer():
    """The shipped model's R and YuNet's landmarks on the sample clip, true focal length:
    PnP's head centre is nearer the truth across the line of sight than the box's and within
    7 % in depth (median; the average face is a little small for the clip's two people:
    ``scripts/check_position.py``, which prints the figures)."""
    pytest.importorskip("asgpose.synth.video", reason="needs the synthetic data modules")
    from asgpose.synth.video import plan_video

    committed_path("app", "models", "asgpose_default.onnx")
    plan = plan_video(8.0, 10.0, (640, 480), 2, 21)  # samples/README.md's command
    f = plan.camera.fx
    hp = asgapp.HeadPose(None, threads=1, focal_px=f, max_faces=2)
    dz, side_pnp, side_box = [], [], []
    with hp.open_video(REPO / CLIP) as video:
        for fr in video:
            c = np.array([p.centre[fr.index] for p in plan.people])
            u = f * c[:, 0] / c[:, 2] + plan.camera.cx
            for face in fr:
                k = int(np.argmin(np.abs(u - (face.box[0] + face.box[2]) / 2)))
                np.testing.assert_allclose(face.position_pnp, head_position_pnp(
                    face.landmarks[None], face.R[None], 640, 480, f)[0])
                for p, out in ((face.position_pnp, side_pnp), (face.position, side_box)):
                    out.append(np.linalg.norm(p[:2] - c[k, :2] * p[2] / c[k, 2]))
                dz.append(face.position_pnp[2] / c[k, 2] - 1)
    assert len(dz) == 160
    assert np.median(np.abs(dz)) < 0.07 and np.max(np.abs(dz)) < 0.2
    assert np.median(side_pnp) < 0.015 and np.median(side_pnp) < 0.6 * np.median(side_box)


BAD_CALLS = {
    "float image": (lambda hp: hp.estimate(np.zeros((8, 8, 3), np.float32)),
                    ExitCode.INPUT_UNREADABLE),
    "missing image": (lambda hp: hp.estimate("no/such.png"), ExitCode.INPUT_UNREADABLE),
    "text as image": (lambda hp: hp.estimate(REPO / "README.md"), ExitCode.INPUT_UNREADABLE),
    "missing video": (lambda hp: hp.open_video("no/such.mp4"), ExitCode.INPUT_UNREADABLE),
    "ftp video": (lambda hp: hp.open_video("ftp://example.com/a.mp4"), ExitCode.UNSUPPORTED_URL),
    "every 0": (lambda hp: hp.tracker(every=0), ExitCode.USAGE),
    "fps 0": (lambda hp: hp.tracker(fps=0), ExitCode.USAGE),
}


@pytest.mark.parametrize("case", sorted(BAD_CALLS))
def test_bad_calls_raise_app_errors(head_pose, case):
    call, code = BAD_CALLS[case]
    with pytest.raises(asgapp.AppError) as e:
        call(head_pose)
    assert e.value.code == code and "\n" not in str(e.value)


@pytest.mark.parametrize("kwargs", [{"provider": "nosuch"}, {"provider": "cuda"},
                                    {"fov_deg": 0}, {"focal_px": -1.0}, {"det_size": 8}])
def test_bad_options_are_usage_errors(model, kwargs):
    import onnxruntime as ort

    if kwargs.get("provider") == "cuda" and "CUDAExecutionProvider" in \
            ort.get_available_providers():
        pytest.skip("CUDA is available here")
    with pytest.raises(AppError) as e:
        asgapp.HeadPose(model, **kwargs)
    assert e.value.code == ExitCode.USAGE


def test_providers_pass_through(model):
    hp = asgapp.HeadPose(model, provider="cpu", threads=1)
    assert hp.estimator.session.get_providers() == ["CPUExecutionProvider"]
    assert hp.detector.session.get_providers() == ["CPUExecutionProvider"]
    from asgapp.ortsession import resolve_providers

    assert resolve_providers(None) == ["CPUExecutionProvider"]
    assert resolve_providers("CPUExecutionProvider") == ["CPUExecutionProvider"]


def test_a_video_closed_early_stops_its_threads(head_pose):
    before = threading.active_count()
    with head_pose.open_video(REPO / CLIP) as video:
        for fr in video:
            if fr.index == 3:
                break
    assert threading.active_count() <= before
    with pytest.raises(AppError) as e:
        list(video)
    assert e.value.code == ExitCode.USAGE  # read once


def test_import_is_light_and_versioned():
    code = ("import sys, asgapp\n"
            "assert 'onnxruntime' not in sys.modules and 'cv2' not in sys.modules\n"
            "import asgpose\n"
            "assert asgapp.__version__ == asgpose.__version__, asgapp.__version__\n"
            "assert callable(asgapp.estimate) and asgapp.ExitCode.USAGE == 2\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert p.stdout.strip() == "ok", p.stderr
