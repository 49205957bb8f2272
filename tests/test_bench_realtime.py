"""The pure parts of ``scripts/bench_realtime.py`` and ``scripts/peer_mediapipe_video.py``:
argument parsing, the commands, the ratios, and the canonical-face fit that gives the
MediaPipe peer its pose. Neither mediapipe nor ``../shared`` is needed (the test on the real
canonical model skips without the data pack)."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from asgpose import geometry
from tests.conftest import REPO, load_script, shared_path

bench = load_script(REPO / "scripts" / "bench_realtime.py")
peer = load_script(REPO / "scripts" / "peer_mediapipe_video.py")

POSES_DEG = [(0.0, 0.0, 0.0), (10.0, -35.0, 5.0), (-20.0, 60.0, -15.0), (30.0, 10.0, 40.0),
             (-5.0, -80.0, 2.0)]


# ---------------------------------------------------------------- arguments and report
def test_defaults():
    a = bench.parse_args([])
    assert a.video == bench.DEFAULT_VIDEO
    assert a.rounds == 3 and a.max_faces == 1
    assert a.tools == ("asgapp", "asgpose-cli", "mediapipe")
    assert a.cpp == REPO / "cpp" / "build" / "asgpose-cli"
    assert a.mediapipe_python == Path(sys.executable)
    assert a.asgapp_args == [] and a.cpp_args == [] and a.mediapipe_args == []


def test_arguments_and_commands(tmp_path):
    a = bench.parse_args(["v.mp4", "--rounds", "5", "--tools", "mediapipe,cpp",
                          "--asgapp-args", "--det-size 320 --every 2",
                          "--cpp-args", "--det-size 320", "--mediapipe-python", "/mp/python",
                          "--canonical", "c.obj", "--max-faces", "2", "--cpp", "/x/cli"])
    assert a.video == Path("v.mp4") and a.rounds == 5
    assert a.tools == ("asgpose-cli", "mediapipe")  # report order, whatever the order given
    assert a.asgapp_args == ["--det-size", "320", "--every", "2"]
    out = tmp_path / "p.csv"
    cmds = bench.commands(a, out)
    assert list(cmds) == ["asgpose-cli", "mediapipe"]
    assert cmds["asgpose-cli"] == ["/x/cli", "video", "v.mp4", "--out", str(out),
                                   "--max-faces", "2", "--quiet", "--det-size", "320"]
    assert cmds["mediapipe"] == ["/mp/python", str(bench.PEER_SCRIPT), "v.mp4", "--canonical",
                                 "c.obj", "--max-faces", "2"]
    a = bench.parse_args(["v.mp4", "--tools", "asgapp", "--asgapp-args", "--det-size 320"])
    assert bench.commands(a, out)["asgapp"] == [
        sys.executable, "-m", "asgapp.cli", "video", "v.mp4", "--out", str(out),
        "--max-faces", "1", "--quiet", "--no-progress", "--det-size", "320"]


@pytest.mark.parametrize("argv", [["--rounds", "0"], ["--tools", "asgapp,fsanet"],
                                  ["--tools", ","], ["--max-faces", "0"]])
def test_bad_arguments_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        bench.parse_args(argv)
    assert e.value.code == 2


def test_parse_tools_aliases():
    assert bench.parse_tools("cpp, python") == ("asgapp", "asgpose-cli")
    with pytest.raises(argparse.ArgumentTypeError):
        bench.parse_tools("opencv")


def test_ratios_from_medians():
    r = bench.ratios({"asgapp": 60.0, "asgpose-cli": 30.0, "mediapipe": 40.0})
    assert r == {"asgapp / MediaPipe": pytest.approx(1.5),
                 "asgpose-cli / asgapp": pytest.approx(0.5)}
    assert bench.ratios({"asgapp": 60.0}) == {"asgapp / MediaPipe": None,
                                              "asgpose-cli / asgapp": None}
    assert bench.ratios({"asgapp": 60.0, "mediapipe": 0.0})["asgapp / MediaPipe"] is None


def test_runs_median_and_report():
    runs = {"asgapp": bench.Runs([100, 100, 100], [2.0, 4.0, 2.5]),
            "mediapipe": bench.Runs([100, 100, 100], [5.0, 5.0, 4.0])}
    assert runs["asgapp"].fps == [50.0, 25.0, 40.0]
    assert runs["asgapp"].median_fps == 40.0
    assert runs["mediapipe"].median_fps == 20.0
    text = bench.report(runs, 3)
    assert "asgapp / MediaPipe: 2.00x" in text
    assert "asgpose-cli / asgapp: n/a" in text
    assert "  40.00" in text  # the median column
    assert bench.fps(10, 0.0) != bench.fps(10, 0.0)  # NaN for a zero time


def test_round_order_rotates():
    tools = ("asgapp", "asgpose-cli", "mediapipe")
    assert [bench.round_order(tools, k)[0] for k in range(4)] == [
        "asgapp", "asgpose-cli", "mediapipe", "asgapp"]
    assert sorted(bench.round_order(tools, 2)) == sorted(tools)


def test_cpu_model():
    text = "Architecture:  x86_64\nModel name:      Intel(R) Xeon(R) Processor\nStepping: 4\n"
    assert bench.cpu_model(text) == "Intel(R) Xeon(R) Processor"
    assert bench.cpu_model("Architecture: arm64\n") == "unknown"


def test_frame_counts(tmp_path):
    p = tmp_path / "poses.csv"
    p.write_text("frame,time_s,face_id,x\n0,0.0,1,1\n0,0.0,2,3\n1,0.04,,\n2,0.08,1,1\n")
    assert bench.csv_frames(p) == 3
    out = 'frame 0: yaw +1.0\n{"tool": "mediapipe", "frames": 30, "faces": 29}\n'
    assert bench.peer_frames(out) == 30
    with pytest.raises(ValueError):
        bench.peer_frames("nothing\n")


def test_missing_tools_are_skipped_with_a_reason(tmp_path):
    a = bench.parse_args(["v.mp4", "--cpp", str(tmp_path / "none"),
                          "--canonical", str(tmp_path / "none.obj")])
    assert "no C++ build" in bench.why_not("asgpose-cli", a)
    assert "canonical face model is absent" in bench.why_not("mediapipe", a)
    (tmp_path / "c.obj").write_text("v 0 0 0\n")
    a = bench.parse_args(["v.mp4", "--canonical", str(tmp_path / "c.obj"),
                          "--mediapipe-python", sys.executable])
    if importlib.util.find_spec("mediapipe") is None:
        assert "cannot import mediapipe" in bench.why_not("mediapipe", a)


def test_missing_video_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit) as e:
        bench.main([str(tmp_path / "none.mp4")])
    assert "video not found" in str(e.value)


# ---------------------------------------------------------------- the canonical-face fit
def _face_like_points(n: int = 468, seed: int = 0) -> np.ndarray:
    """A face-sized cloud in the head frame H (cm; y up, z out of the face)."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * np.array([6.0, 8.0, 3.0])


def _landmarks_of(points_h: np.ndarray, R: np.ndarray, width: int, height: int,
                  scale: float = 11.0, shift=(320.0, 200.0, 5.0)) -> np.ndarray:
    """FaceMesh-style normalised landmarks of a head at pose R (``X_V = s R^T X_H + t``)."""
    v = scale * points_h @ R + np.asarray(shift)  # rows: s R^T x + t
    cam = v * np.array([1.0, -1.0, -1.0])  # C = D V
    return cam / np.array([width, height, width])


@pytest.mark.parametrize("pose", POSES_DEG)
def test_kabsch_recovers_a_known_rotation(pose):
    src = _face_like_points()
    A = geometry.euler_deg_to_matrix(np.array(pose))
    dst = 3.7 * src @ A.T + np.array([10.0, -4.0, 2.0])  # scale and shift do not matter
    w = np.linspace(0.1, 1.0, len(src))
    for weights in (None, w):
        assert np.abs(peer.kabsch(src, dst, weights) - A).max() < 1e-6


def test_kabsch_returns_a_proper_rotation_for_a_mirrored_cloud():
    src = _face_like_points()
    A = peer.kabsch(src, src * np.array([-1.0, 1.0, 1.0]))
    assert np.linalg.det(A) == pytest.approx(1.0)
    assert np.abs(A @ A.T - np.eye(3)).max() < 1e-12


@pytest.mark.parametrize("pose", POSES_DEG)
def test_pose_from_landmarks_in_the_projects_convention(pose):
    """Landmarks made from a head at a known pose (docs/CONVENTIONS.md) give that pose back,
    whatever the image's aspect ratio."""
    pts = _face_like_points(seed=1)
    R = geometry.euler_deg_to_matrix(np.array(pose))
    xyz = _landmarks_of(pts, R, 640, 360)
    R_fit = peer.pose_from_landmarks(xyz, 640, 360, pts, peer.canonical_weights(pts))
    assert np.abs(R_fit - R).max() < 1e-6
    assert np.abs(geometry.matrix_to_euler_deg(R_fit) - np.array(pose)).max() < 1e-5


def test_pose_signs():
    """yaw > 0 turns the nose (the point furthest out of the face) to the image's left; pitch
    > 0 raises it (docs/CONVENTIONS.md)."""
    pts = _face_like_points(seed=2)
    nose = int(np.argmax(pts[:, 2]))
    front = _landmarks_of(pts, np.eye(3), 640, 480)
    for pose, axis, sign in (((0.0, 20.0, 0.0), 0, -1), ((20.0, 0.0, 0.0), 1, -1)):
        xyz = _landmarks_of(pts, geometry.euler_deg_to_matrix(np.array(pose)), 640, 480)
        moved = (xyz[nose] - xyz.mean(0)) - (front[nose] - front.mean(0))
        assert np.sign(moved[axis]) == sign  # image x left, image y up (y grows down)


def test_weights_follow_the_nose_base():
    pts = np.array([[0.0, 5.0, 1.0], [0.0, 1.0, 1.0], [0.0, 2.0, 1.0], [0.0, -3.0, 1.0]])
    # vertex 2 is the nose base: at and above it 1, below it 0.1
    assert peer.canonical_weights(pts).tolist() == [1.0, 0.1, 1.0, 0.1]
    assert peer.canonical_weights(pts, uniform=True).tolist() == [1.0] * 4


def test_read_canonical_checks_the_vertex_count(tmp_path):
    with pytest.raises(FileNotFoundError):
        peer.read_canonical(tmp_path / "none.obj")
    p = tmp_path / "small.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nf 1 2 1\n")
    with pytest.raises(ValueError, match="468"):
        peer.read_canonical(p)
    p.write_text("# comment\n" + "".join(f"v {k} {-k} {k * 0.5}\nvt 0 0\n" for k in range(468)))
    can = peer.read_canonical(p)
    assert can.shape == (468, 3) and can[3].tolist() == [3.0, -3.0, 1.5]


@pytest.mark.shared
@pytest.mark.parametrize("pose", POSES_DEG)
def test_fit_on_the_canonical_model(pose):
    """A rotated copy of MediaPipe's canonical face is fitted back to its rotation (1e-6)."""
    can = peer.read_canonical(shared_path("peers", "mediapipe", "canonical_face_model.obj"))
    A = geometry.euler_deg_to_matrix(np.array(pose))
    assert np.abs(peer.kabsch(can, can @ A.T, peer.canonical_weights(can)) - A).max() < 1e-6
    R_fit = peer.pose_from_landmarks(_landmarks_of(can, A, 640, 360), 640, 360, can,
                                     peer.canonical_weights(can))
    assert np.abs(R_fit - A).max() < 1e-6
