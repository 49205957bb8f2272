"""The C++ client (cpp/) against the Python runtime: same geometry, same CSV, same exit codes.

Uses the build in ``$ASGPOSE_CPP_BUILD`` (CTest sets it) or ``cpp/build``; builds it with
``scripts/build_cpp.sh --no-test`` when absent. Skips when cmake or the Debian OpenCV / Eigen
headers are missing. Pose models: a stand-in ONNX with the export contract
(``cpp/tests/make_standin_model.py``) and, for the slow tests, a randomly initialised
ResNet-18 ASG model exported by ``asgexport``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asgpose import geometry
from tests import test_app_reliability as reliability
from tests.conftest import REPO, committed_path, load_script, shared_path

CPP = REPO / "cpp"
HEADERS = (Path("/usr/include/opencv4/opencv2/dnn.hpp"), Path("/usr/include/eigen3/Eigen/Dense"))
ANGLE_TOL = 0.1  # degrees: the parity bound
PY_CLI = ("import sys; sys.argv[0] = 'asgapp'; from asgapp.cli import app; app()",)
LANDMARK_COLUMNS = tuple(f"{n}_{a}" for n in ("reye", "leye", "nose", "rmouth", "lmouth")
                         for a in "xy")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@pytest.fixture(scope="session")
def cpp_build() -> Path:
    missing = [str(h) for h in HEADERS if not h.exists()]
    if shutil.which("cmake") is None or shutil.which("c++") is None or missing:
        pytest.skip(f"C++ toolchain absent (cmake, c++, {', '.join(missing) or 'headers ok'})")
    if "ASGPOSE_CPP_BUILD" in os.environ:  # CTest: that build, as it is
        build = Path(os.environ["ASGPOSE_CPP_BUILD"])
        need = [build / "asgpose-cli", build / "tests" / "asgpose_geometry_io"]
        if not all(p.exists() for p in need):
            pytest.fail(f"ASGPOSE_CPP_BUILD={build} lacks {need}")
        return build
    build = CPP / "build"
    # Configure if needed, then an incremental build (about a second when up to date).
    cmd = (["cmake", "--build", str(build), "-j", "2"] if (build / "CMakeCache.txt").exists()
           else ["bash", str(REPO / "scripts" / "build_cpp.sh"), "--no-test",
                 "--no-install-check"])
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        pytest.fail(f"C++ build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return build


def _load_standin():
    return load_script(CPP / "tests" / "make_standin_model.py")


@pytest.fixture(scope="session")
def standin_model(tmp_path_factory) -> Path:
    pytest.importorskip("onnx")
    out = tmp_path_factory.mktemp("models") / "standin.onnx"
    import onnx

    onnx.save(_load_standin().build(224), str(out))
    return out


@pytest.fixture(scope="session")
def resnet_model(tmp_path_factory) -> Path:
    """The real architecture, randomly initialised, through the project's exporter."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("asgexport.onnx_export")
    from asgexport.onnx_export import export_onnx

    from asgpose.models import create_model

    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = create_model("asg", backbone="resnet18", input_size=224, pretrained=None)
    return export_onnx(model, tmp_path_factory.mktemp("models") / "asg_random.onnx")


def run_cpp(build: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(build / "asgpose-cli"), *args, "--threads", "1"],
                          capture_output=True, text=True, timeout=600, env=_env())


def run_py(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", *PY_CLI, *args, "--threads", "1",
                           "--no-progress"],
                          capture_output=True, text=True, timeout=600, env=_env(), cwd=REPO)


def read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        return list(r.fieldnames or []), list(r)


def compare_csv(py_csv: Path, cpp_csv: Path, same_pixels: bool = True) -> dict[str, float]:
    """Assert the same rows (frame, face_id, time) and boxes; return the max differences.

    ``same_pixels=False``: the two FFmpeg builds decode the video differently (HEVC), so only
    the rows, ids and a loose agreement are checked.
    """
    hp, rp = read_rows(py_csv)
    hc, rc = read_rows(cpp_csv)
    assert hp == hc
    assert [(r["frame"], r["time_s"], r["face_id"]) for r in rp] == \
           [(r["frame"], r["time_s"], r["face_id"]) for r in rc]
    out: dict[str, float] = {}
    for col in hp[3:]:
        vals = [(a[col], b[col]) for a, b in zip(rp, rc, strict=True)]
        assert all((a == "") == (b == "") for a, b in vals), col
        d = [abs(float(a) - float(b)) for a, b in vals if a != ""]
        out[col] = max(d) if d else 0.0
    if not same_pixels:
        assert max(out[c] for c in ("yaw", "pitch", "roll")) < 1.0, out
        return out
    for col in ("x", "y", "w", "h", *LANDMARK_COLUMNS):
        assert out[col] <= 0.011, (col, out[col])  # last digit of %.2f
    for col in ("pos_x", "pos_y", "pos_z"):
        assert out[col] <= 1e-3, (col, out[col])  # the boxes' last digit, through f h / z
    assert out["det_score"] <= 2e-4
    for col in ("yaw", "pitch", "roll"):
        assert out[col] < ANGLE_TOL, (col, out[col])
    for k in range(9):
        assert out[f"r{k // 3}{k % 3}"] < 2e-3
    assert out["confidence"] <= 2e-3
    return out


def both(build: Path, tmp_path: Path, video: Path, model: Path, *opts: str,
         same_pixels: bool = True) -> dict[str, float]:
    py_csv, cpp_csv = tmp_path / "py.csv", tmp_path / "cpp.csv"
    rp = run_py("video", str(video), "--out", str(py_csv), "--model", str(model), *opts)
    assert rp.returncode == 0, rp.stderr
    rc = run_cpp(build, "video", str(video), "--out", str(cpp_csv), "--model", str(model), *opts)
    assert rc.returncode == 0, rc.stderr
    return compare_csv(py_csv, cpp_csv, same_pixels)


# ------------------------------------------------------------------ geometry


def test_geometry_matches_python(cpp_build: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    R = geometry.random_rotations(60, rng)
    mats = np.concatenate([
        R,                                                  # exact rotations
        R[:20] * rng.uniform(0.05, 1.0, (20, 1, 1)),        # raw expected vectors: shorter
        R[20:40] + rng.normal(scale=0.3, size=(20, 3, 3)),  # noisy
        R[40:50] @ np.diag([1.0, 1.0, -0.3]),               # det < 0: needs the correction
        geometry.euler_deg_to_matrix(np.array([[20, 90, 15], [-30, -90, 40], [0, 90, 0]])),
    ])
    eul = np.concatenate([rng.uniform(-np.pi, np.pi, (30, 3)),
                          np.deg2rad([[10, 90, 20], [0, -90, 0], [179.9, 0, -179.9]])])
    pairs = list(zip(mats[:30], mats[30:60], strict=True))
    f = tmp_path / "geom.txt"
    lines = ["M " + " ".join(repr(float(v)) for v in m.reshape(9)) for m in mats]
    lines += ["E " + " ".join(repr(float(v)) for v in e) for e in eul]
    lines += ["F " + " ".join(repr(float(v)) for v in np.r_[a.reshape(9), b.reshape(9)])
              for a, b in pairs]
    f.write_text("\n".join(lines) + "\n")
    r = subprocess.run([str(cpp_build / "tests" / "asgpose_geometry_io"), str(f)],
                       capture_output=True, text=True, check=True)
    out = r.stdout.strip().splitlines()
    assert len(out) == len(mats) + len(eul) + len(pairs)
    for m, line in zip(mats, out[: len(mats)], strict=True):
        t = line.split()
        got_R = np.array(t[1:10], float).reshape(3, 3)
        got_E = np.array(t[11:14], float)
        got_Q = np.array(t[15:24], float).reshape(3, 3)
        got_C = float(t[25])
        np.testing.assert_allclose(got_R, geometry.nearest_rotation(m), atol=1e-6)
        assert abs(np.linalg.det(got_R) - 1.0) < 1e-9
        np.testing.assert_allclose(got_E, geometry.matrix_to_euler(m), atol=1e-6)
        np.testing.assert_allclose(got_Q, geometry.to_camera_orientation(m), atol=1e-12)
        assert got_C == pytest.approx(np.linalg.norm(m, axis=0).mean(), abs=1e-12)
    for e, line in zip(eul, out[len(mats):len(mats) + len(eul)], strict=True):
        got = np.array(line.split()[1:10], float).reshape(3, 3)
        np.testing.assert_allclose(got, geometry.euler_to_matrix(e), atol=1e-12)
    for (a, b), line in zip(pairs, out[len(mats) + len(eul):], strict=True):
        t = line.split()
        np.testing.assert_allclose(np.array(t[1:10], float).reshape(3, 3), geometry.mirror_x(a),
                                   atol=1e-15)
        np.testing.assert_allclose(np.array(t[11:20], float).reshape(3, 3),
                                   geometry.flip_average(a, b), atol=1e-15)


def test_constants_match_python(cpp_build: Path) -> None:
    from asgapp import detector, smoothing, tracker

    from asgpose import crop

    r = subprocess.run([str(cpp_build / "asgpose-cli"), "config"], capture_output=True,
                       text=True, check=True)
    cfg = dict(line.split("=", 1) for line in r.stdout.split())
    assert float(cfg["crop.DETECTION_SCALE"]) == crop.DETECTION_SCALE
    assert (float(cfg["crop.DETECTION_SHIFT_X"]),
            float(cfg["crop.DETECTION_SHIFT_Y"])) == tuple(crop.DETECTION_SHIFT)
    assert float(cfg["detector.SCORE_THRESHOLD"]) == np.float32(detector.SCORE_THRESHOLD)
    assert float(cfg["detector.NMS_IOU"]) == detector.NMS_IOU
    assert float(cfg["detector.MIN_FACE"]) == detector.MIN_FACE
    assert int(cfg["detector.DET_SIZE"]) == detector.DET_SIZE
    assert float(cfg["tracker.IOU_MIN"]) == tracker.IOU_MIN
    assert int(cfg["tracker.MAX_MISSES"]) == tracker.MAX_MISSES
    assert int(cfg["tracker.MIN_HITS"]) == tracker.MIN_HITS
    assert float(cfg["tracker.VEL_KEEP"]) == tracker.VEL_KEEP
    assert float(cfg["smoothing.MIN_CUTOFF"]) == smoothing.MIN_CUTOFF
    assert float(cfg["smoothing.BETA"]) == smoothing.BETA
    assert float(cfg["smoothing.D_CUTOFF"]) == smoothing.D_CUTOFF
    from asgapp import camera

    assert float(cfg["camera.FACE_HEIGHT_M"]) == camera.FACE_HEIGHT_M
    assert float(cfg["camera.DEFAULT_FOV_DEG"]) == camera.DEFAULT_FOV_DEG
    from asgapp import roi

    assert int(cfg["roi.ROI_SIZE"]) == roi.ROI_SIZE
    assert float(cfg["roi.ROI_SCALE"]) == roi.ROI_SCALE
    assert int(cfg["roi.ROI_FULL_EVERY"]) == roi.ROI_FULL_EVERY
    assert float(cfg["roi.ROI_MIN_SCORE"]) == roi.ROI_MIN_SCORE
    assert int(cfg["roi.ROI_MAX_TRACKS"]) == roi.ROI_MAX_TRACKS
    assert int(cfg["roi.ROI_CROWD_HOLD"]) == roi.ROI_CROWD_HOLD


def test_csv_header_matches_python(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    """Schema 2 in both: the old 21 columns first, then the landmarks and the position."""
    from asgapp.sinks import HEADER

    video = _noise_clip(tmp_path, frames=2)
    r = run_cpp(cpp_build, "video", str(video), "--model", str(standin_model), "-q")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == HEADER
    assert lines[1] == "0,0.0000" + "," * (len(HEADER.split(",")) - 2)


def test_crop_matches_python(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    """The C++ crop resamples like asgpose.crop.crop (pip OpenCV) to within 1 grey level."""
    import cv2

    from asgpose import crop

    video = shared_path("data", "videos", "py-feat", "single_face.mp4")
    ok, img = cv2.VideoCapture(str(video)).read()
    assert ok
    rng = np.random.default_rng(3)
    for _ in range(4):
        x0, y0, side = rng.uniform(-100, 500), rng.uniform(-100, 300), rng.uniform(30, 500)
        box = np.array([x0, y0, x0 + side, y0 + side * rng.uniform(0.8, 1.2)])
        prefix = tmp_path / "probe"
        subprocess.run([str(cpp_build / "tests" / "asgpose_probe"), str(video), str(standin_model),
                        *(repr(float(v)) for v in box), str(prefix)], check=True,
                       capture_output=True)
        got = np.fromfile(f"{prefix}.crop.raw", np.uint8).reshape(224, 224, 3).astype(int)
        d = np.abs(got - crop.crop(img, box, 224))
        assert d.max() <= 1 and (d > 0).mean() < 1e-3


# ------------------------------------------------------------------ whole videos


def test_video_parity_single_face(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    video = shared_path("data", "videos", "py-feat", "single_face.mp4")
    d = both(cpp_build, tmp_path, video, standin_model)
    assert max(d["yaw"], d["pitch"], d["roll"]) < 0.02


def test_video_parity_synth_clip(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    video = committed_path("samples", "synth_clip.mp4")
    both(cpp_build, tmp_path, video, standin_model)


def test_video_parity_roi_detection(cpp_build: Path, standin_model: Path,
                                    tmp_path: Path) -> None:
    """Detection on a budget, mirrored: the same frames get regions or the full frame (the
    rows would differ otherwise), and the regions the same pixels (asgapp.roi.region_box's
    grid), so the boxes agree to the last digit instead of drifting apart."""
    video = committed_path("samples", "synth_clip.mp4")
    both(cpp_build, tmp_path, video, standin_model, "--roi-detection")
    _, rows = read_rows(tmp_path / "py.csv")
    assert sum(1 for r in rows if r["face_id"]) == 160  # every face of the clip
    both(cpp_build, tmp_path, video, standin_model, "--roi-detection", "--roi-size", "96",
         "--roi-scale", "1.7", "--roi-full-every", "4", "--roi-min-score", "0.8",
         "--every", "2", "--max-faces", "1")


@pytest.mark.parametrize("args", [["--roi-size", "100"], ["--roi-size", "16"],
                                  ["--roi-scale", "0.5"], ["--roi-full-every", "0"],
                                  ["--roi-min-score", "1.5"]])
def test_bad_roi_option_same_exit_code(cpp_build: Path, standin_model: Path, tmp_path: Path,
                                       args: list[str]) -> None:
    video = _noise_clip(tmp_path, frames=2)
    for who, run in (("py", run_py), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        r = run("video", str(video), "--out", str(tmp_path / "p.csv"), "--model",
                str(standin_model), *args)
        _one_line(who, r, 2)
        assert not (tmp_path / "p.csv").exists()


def test_cpp_runs_flip_averaging_as_one_batch(cpp_build: Path, tmp_path: Path) -> None:
    """The shipped model passes the load-time check, so its crop and mirror go through
    cv::dnn as one batch of 2 (test_flip_average_parity: the same poses as Python); with
    flip averaging off nothing is batched."""
    shipped = str(committed_path("app", "models", "asgpose_default.onnx"))
    tool = str(cpp_build / "tests" / "asgpose_bench_model")
    for flip, want in (("1", "flip=1 flip_batched=1"), ("0", "flip=0 flip_batched=0")):
        r = subprocess.run([tool, shipped, "--runs", "1", "--threads", "1", "--flip", flip],
                           capture_output=True, text=True, timeout=120, env=_env())
        assert r.returncode == 0 and want in r.stdout, (r.stdout, r.stderr)
    r = subprocess.run([tool, shipped, "--runs", "1", "--threads", "1", "--flip", "1",
                        "--flip-batch", "0"], capture_output=True, text=True, timeout=120,
                       env=_env())
    assert "flip_batched=0" in r.stdout


def test_quantised_model_runs_in_python_and_is_one_line_in_cpp(cpp_build: Path,
                                                              standin_model: Path,
                                                              tmp_path: Path) -> None:
    """An int8 file (QDQ, as asgexport.quantize writes it): asgapp runs it; Debian's
    cv::dnn cannot, and says why in one line, exit code 7."""
    q = pytest.importorskip("onnxruntime.quantization")
    import onnx

    class Reader(q.CalibrationDataReader):
        def __init__(self) -> None:
            rng = np.random.default_rng(0)
            self.it = iter([{"input": rng.normal(size=(2, 3, 224, 224)).astype(np.float32)}])

        def get_next(self):
            return next(self.it, None)

    path = tmp_path / "int8.onnx"
    q.quantize_static(str(standin_model), str(path), Reader(), quant_format=q.QuantFormat.QDQ,
                      weight_type=q.QuantType.QInt8, activation_type=q.QuantType.QUInt8)
    m = onnx.load(str(path))
    m.metadata_props.add(key="asgpose.quantization", value="int8 QDQ (onnxruntime)")
    onnx.save(m, str(path))
    video = _noise_clip(tmp_path, frames=2)
    rp = run_py("video", str(video), "--out", str(tmp_path / "p.csv"), "--model", str(path))
    assert rp.returncode == 0, rp.stderr
    rc = run_cpp(cpp_build, "video", str(video), "--out", str(tmp_path / "c.csv"), "--model",
                 str(path))
    _one_line("cpp", rc, 7)
    assert "quantised (asgpose.quantization=int8 QDQ (onnxruntime))" in rc.stderr


def test_video_parity_options(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    """--every (held boxes), --max-faces and the One-Euro smoother, mirrored."""
    video = shared_path("data", "videos", "py-feat", "single_face.mp4")
    both(cpp_build, tmp_path, video, standin_model, "--every", "3", "--max-faces", "1",
         "--smooth")


def test_video_parity_variable_frame_rate(cpp_build: Path, standin_model: Path,
                                          tmp_path: Path) -> None:
    """Both clients write the container's timestamps (known answers: 1/24 s, then 1/40 s
    frames in a file whose header says 30 fps), on the faces of the sample clip."""
    from tests.test_app_timestamps import VFR_DELTAS, vfr_times, write_vfr_mp4

    video = write_vfr_mp4(tmp_path / "vfr.mp4", n=len(VFR_DELTAS))
    both(cpp_build, tmp_path, video, standin_model, "--smooth")
    _, rows = read_rows(tmp_path / "cpp.csv")
    assert [r["time_s"] for r in rows] == [f"{t:.4f}" for t in vfr_times()]


def test_video_parity_camera_options(cpp_build: Path, standin_model: Path,
                                     tmp_path: Path) -> None:
    """--focal-px and --fov move the head position the same way in both."""
    video = committed_path("samples", "synth_clip.mp4")
    both(cpp_build, tmp_path, video, standin_model, "--focal-px", "614.67")
    _, rows = read_rows(tmp_path / "cpp.csv")
    r = next(r for r in rows if r["face_id"])
    assert float(r["pos_z"]) == pytest.approx(614.67 * 0.19 / float(r["h"]), rel=1e-3)
    both(cpp_build, tmp_path, video, standin_model, "--fov", "75", "--every", "2")


@pytest.mark.slow
def test_video_parity_faces_appear_and_vanish(cpp_build: Path, standin_model: Path,
                                              tmp_path: Path) -> None:
    """A face, then a cut to a cartoon: rows with empty pose fields, ids identical.

    The file is HEVC: pip OpenCV's FFmpeg and Debian's libavcodec 59 decode it up to 8 grey
    levels apart (65% of pixels; H.264 decodes identically), hence the loose angle bound.
    """
    video = shared_path("data", "videos", "py-feat", "face_noface.mov")
    both(cpp_build, tmp_path, video, standin_model, "--smooth", same_pixels=False)
    _, rows = read_rows(tmp_path / "cpp.csv")
    assert any(r["face_id"] == "" for r in rows) and any(r["face_id"] != "" for r in rows)
    # 30 fps, then 24 fps: the container's times (Debian's OpenCV reports none for the last
    # two frames; the rule extends the rate before them, which gives the same values).
    from tests.test_app_timestamps import _face_noface_times

    times = {r["frame"]: r["time_s"] for r in rows}
    assert [times[str(k)] for k in range(169)] == _face_noface_times()


@pytest.mark.slow
def test_video_parity_many_faces(cpp_build: Path, standin_model: Path, tmp_path: Path) -> None:
    """A 1080p crowd: several tracks, the same ids in both clients."""
    video = shared_path("data", "videos", "facenet-pytorch", "video.mp4")
    both(cpp_build, tmp_path, video, standin_model, "--every", "2")
    _, rows = read_rows(tmp_path / "cpp.csv")
    assert len({r["face_id"] for r in rows if r["face_id"]}) >= 4


@pytest.mark.slow
def test_video_parity_resnet18(cpp_build: Path, resnet_model: Path, tmp_path: Path) -> None:
    """The real architecture (random weights: near-uniform outputs, the worst case)."""
    video = shared_path("data", "videos", "py-feat", "single_face.mp4")
    both(cpp_build, tmp_path, video, resnet_model)


@pytest.mark.slow
def test_video_parity_folder_and_image(cpp_build: Path, standin_model: Path,
                                       tmp_path: Path) -> None:
    """A folder of recordings is one stream (frames and times continue); a still image."""
    import cv2

    single = shared_path("data", "videos", "py-feat", "single_face.mp4")
    folder = tmp_path / "rec"
    folder.mkdir()
    shutil.copy(single, folder / "b.mp4")
    shutil.copy(single, folder / "a.MP4")
    (folder / "notes.txt").write_text("not a video\n")
    both(cpp_build, tmp_path, folder, standin_model, "--smooth")
    _, rows = read_rows(tmp_path / "cpp.csv")
    assert rows[-1]["frame"] == "143" and rows[-1]["time_s"] == "4.7667"
    ok, img = cv2.VideoCapture(str(single)).read()
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), img)
    both(cpp_build, tmp_path, still, standin_model)


def test_both_clients_default_to_the_shipped_model(cpp_build: Path, tmp_path: Path) -> None:
    """No --model: both find the packaged default model, and track the committed sample clip
    with the same faces, ids and angles (a trained model, not random weights). asgapp runs
    the fp32 file with ``--precision fp32``; its default on a VNNI CPU is the int8 copy, which
    the C++ client cannot load (docs/PIPELINE.md §4)."""
    committed_path("app", "models", "asgpose_default.onnx")
    video = committed_path("samples", "synth_clip.mp4")
    py_csv, cpp_csv = tmp_path / "py.csv", tmp_path / "cpp.csv"
    rp = run_py("video", str(video), "--out", str(py_csv), "--precision", "fp32")
    assert rp.returncode == 0, rp.stderr
    rc = run_cpp(cpp_build, "video", str(video), "--out", str(cpp_csv))
    assert rc.returncode == 0, rc.stderr
    compare_csv(py_csv, cpp_csv, True)
    _, rows = read_rows(cpp_csv)
    assert len({r["face_id"] for r in rows if r["face_id"]}) >= 2  # the clip's two people


def test_model_without_metadata(cpp_build: Path, tmp_path: Path) -> None:
    """No asgpose.* metadata: both clients take S from the input shape (here 160)."""
    import onnx

    model = tmp_path / "nometa.onnx"
    onnx.save(_load_standin().build(160, metadata=False, seed=1), str(model))
    video = shared_path("data", "videos", "py-feat", "single_face.mp4")
    both(cpp_build, tmp_path, video, model, "--every", "4")


# ------------------------------------------------------------------ bad input


def _truncated(tmp: Path) -> Path:
    src = shared_path("data", "videos", "py-feat", "single_face.mp4").read_bytes()
    p = tmp / "truncated.mp4"
    p.write_bytes(src[: len(src) // 3])
    return p


def _zero_frames(tmp: Path) -> Path:
    import cv2

    p = tmp / "zero.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    w.release()
    return p


BAD = {
    # name: (make input, extra options, expected code or None for "whatever Python says")
    "missing": (lambda t: t / "nope.mp4", (), 3),
    "directory": (lambda t: t, (), 3),
    "not_video": (lambda t: (t / "x.mp4").write_text("hello\n" * 100) and t / "x.mp4", (), 3),
    "empty_file": (lambda t: (t / "e.mp4").write_bytes(b"") or t / "e.mp4", (), 3),
    "truncated": (_truncated, (), None),
    "zero_frames": (_zero_frames, (), None),
    "ftp_url": (lambda t: "ftp://example.com/a.mp4", (), 6),
    "usage_every0": (lambda t: "x.mp4", ("--every", "0"), 2),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_same_exit_code(cpp_build: Path, standin_model: Path, tmp_path: Path,
                                  case: str) -> None:
    make, extra, expected = BAD[case]
    src = str(make(tmp_path))
    outs = {}
    for who, run in (("py", lambda *a: run_py(*a)), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        out = tmp_path / f"{who}.csv"
        r = run("video", src, "--out", str(out), "--model", str(standin_model), *extra)
        outs[who] = r.returncode
        assert r.returncode != 0, (who, r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.strip(), (who, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, (who, r.stderr)
        assert not out.exists(), who
        assert not list(tmp_path.glob(f".{who}.csv.*")), who  # no temporary left behind
    assert outs["cpp"] == outs["py"], outs
    if expected is not None:
        assert outs["cpp"] == expected


def _broken_model(t: Path) -> Path:
    p = t / "broken.onnx"
    p.write_bytes(b"\x08\x07garbage" * 50)
    return p


@pytest.mark.parametrize("case", ["missing_model", "broken_model", "missing_out_dir",
                                  "out_is_dir"])
def test_bad_model_or_output_same_exit_code(cpp_build: Path, standin_model: Path,
                                            tmp_path: Path, case: str) -> None:
    video = str(shared_path("data", "videos", "py-feat", "single_face.mp4"))
    model = {"missing_model": tmp_path / "none.onnx",
             "broken_model": _broken_model(tmp_path)}.get(case, standin_model)
    out = {"missing_out_dir": tmp_path / "no" / "such" / "dir" / "p.csv",
           "out_is_dir": tmp_path}.get(case, tmp_path / "p.csv")
    expected = 9 if case.endswith(("dir", "out_dir")) and "model" not in case else 7
    codes = {}
    for who, run in (("py", run_py), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        r = run("video", video, "--out", str(out), "--model", str(model))
        codes[who] = r.returncode
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) >= 1
    assert codes == {"py": expected, "cpp": expected}


def _noise_clip(tmp: Path, frames: int = 12) -> Path:
    import cv2

    rng = np.random.default_rng(0)
    p = tmp / "clip.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (160, 120))
    for _ in range(frames):
        w.write(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
    w.release()
    return p


def _one_line(who: str, r: subprocess.CompletedProcess, code: int) -> None:
    assert r.returncode == code, (who, r.returncode, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, (who,
                                                                                      r.stderr)


SAME_FILE = {
    # case: (options given after `video x.avi`, the file that must survive)
    "out is the input": (["--out", "x.avi"], "x.avi"),
    "out is ./input": (["--out", "./x.avi"], "x.avi"),
    "out is a symlink to it": (["--out", "link.avi"], "x.avi"),
    "out is a hard link to it": (["--out", "hard.avi"], "x.avi"),
    "annotate is the input": (["--out", "o.csv", "--annotate", "x.avi"], "x.avi"),
    "out is annotate": (["--out", "o.avi", "--annotate", "./o.avi"], None),
}


@pytest.mark.parametrize("case", sorted(SAME_FILE))
def test_outputs_never_replace_inputs_in_both(cpp_build: Path, standin_model: Path,
                                              tmp_path: Path, case: str) -> None:
    """An output on an input (or on another output) is refused before anything is written."""
    shutil.copy(_noise_clip(tmp_path), tmp_path / "x.avi")
    (tmp_path / "link.avi").symlink_to("x.avi")
    os.link(tmp_path / "x.avi", tmp_path / "hard.avi")
    before = sorted(tmp_path.iterdir())
    data = (tmp_path / "x.avi").read_bytes()
    opts, _ = SAME_FILE[case]
    for who, cmd in (("py", [sys.executable, "-c", *PY_CLI]),
                     ("cpp", [str(cpp_build / "asgpose-cli")])):
        r = subprocess.run([*cmd, "video", "x.avi", *opts, "--model", str(standin_model)],
                           capture_output=True, text=True, timeout=600, env=_env(),
                           cwd=tmp_path)
        _one_line(who, r, 9)
        assert (tmp_path / "x.avi").read_bytes() == data, who
        assert sorted(tmp_path.iterdir()) == before, who  # no output, no temporary


BAD_METADATA = {
    "negative size": {"asgpose.input_size": "-5"},
    "size not a number": {"asgpose.input_size": "224x"},
    "size contradicts the input": {"asgpose.input_size": "160"},
    "zero std": {"asgpose.std": "0,0,0"},
    "nan mean": {"asgpose.mean": "nan,0.4,0.4"},
    "four stds": {"asgpose.std": "0.2,0.2,0.2,"},
    "confidence tables not JSON": {"asgpose.confidence_quantiles": "{one_minus_norm: [0, 1]}"},
    "confidence table decreasing": {
        "asgpose.confidence_quantiles": '{"one_minus_norm": [0, 1], "abs_yaw": [5, 1]}'},
    "confidence table NaN": {
        "asgpose.confidence_quantiles": '{"one_minus_norm": [0, NaN], "abs_yaw": [0, 1]}'},
}


@pytest.mark.parametrize("case", sorted(BAD_METADATA))
def test_bad_metadata_same_exit_code(cpp_build: Path, tmp_path: Path, case: str) -> None:
    import onnx

    model = _load_standin().build(224)
    for prop in model.metadata_props:
        prop.value = BAD_METADATA[case].get(prop.key, prop.value)
    for key in BAD_METADATA[case].keys() - {p.key for p in model.metadata_props}:
        entry = model.metadata_props.add()  # a key the stand-in does not have
        entry.key, entry.value = key, BAD_METADATA[case][key]
    path = tmp_path / "bad.onnx"
    onnx.save(model, str(path))
    video = _noise_clip(tmp_path)
    for who, run in (("py", run_py), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        out = tmp_path / f"{who}.csv"
        r = run("video", str(video), "--out", str(out), "--model", str(path))
        _one_line(who, r, 7)
        assert not out.exists()


def test_shipped_model_with_a_contradicting_input_size_is_refused(cpp_build: Path,
                                                                 tmp_path: Path) -> None:
    """The issue's file: the shipped model (input 128) stamped asgpose.input_size=224. The
    C++ client ran it on 224-px crops (yaw -19.3 deg where the real model says -0.7)."""
    import onnx

    model = onnx.load(str(committed_path("app", "models", "asgpose_default.onnx")))
    for prop in model.metadata_props:
        if prop.key == "asgpose.input_size":
            prop.value = "224"
    path = tmp_path / "restamped.onnx"
    onnx.save(model, str(path))
    video = committed_path("samples", "synth_clip.mp4")
    for who, run in (("py", run_py), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        r = run("video", str(video), "--out", str(tmp_path / "p.csv"), "--model", str(path))
        _one_line(who, r, 7)
        assert "contradicts the declared input size 128x128" in r.stderr, who


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_full_stdout_same_exit_code(cpp_build: Path, standin_model: Path,
                                    tmp_path: Path) -> None:
    video = _noise_clip(tmp_path)
    for who, cmd in (("py", [sys.executable, "-c", *PY_CLI]),
                     ("cpp", [str(cpp_build / "asgpose-cli")])):
        with open("/dev/full", "w") as full:
            r = subprocess.run([*cmd, "video", str(video), "--model", str(standin_model)],
                               stdout=full, stderr=subprocess.PIPE, text=True, timeout=600,
                               env=_env())
        _one_line(who, r, 9)
        assert "cannot write to stdout" in r.stderr, who


full_disk = reliability.full_disk  # a tiny tmpfs filled up (root), else a file-size limit


@pytest.mark.parametrize("output", ["csv", "annotated .avi", "annotated .mp4"])
def test_full_disk_same_exit_code(cpp_build: Path, standin_model: Path, tmp_path: Path,
                                  full_disk, output: str) -> None:
    """No temporary file is left, and a video OpenCV could not write is not committed."""
    d, kw = full_disk
    if kw:
        pytest.skip("needs a really full disk (a tmpfs, as root); the size limit kills C++")
    video = _noise_clip(tmp_path)
    for who, run in (("py", run_py), ("cpp", lambda *a: run_cpp(cpp_build, *a))):
        opts = (["--out", str(d / "p.csv")] if output == "csv" else
                ["--out", str(tmp_path / f"{who}.csv"), "--annotate",
                 str(d / f"a{output.split()[-1]}")])
        r = run("video", str(video), "--model", str(standin_model), *opts)
        _one_line(who, r, 9)
        assert reliability._files(d) == [], who


def test_closed_stdout_ends_both_quietly(cpp_build: Path, standin_model: Path,
                                         tmp_path: Path) -> None:
    """`video V | head`: exit 141 (128 + SIGPIPE) without a message, in both clients."""
    video = _noise_clip(tmp_path, frames=600)
    for who, cmd in (("py", [sys.executable, "-c", *PY_CLI]),
                     ("cpp", [str(cpp_build / "asgpose-cli")])):
        proc = subprocess.Popen([*cmd, "video", str(video), "--model", str(standin_model),
                                 "--threads", "1"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=_env())
        assert proc.stdout.readline().startswith("frame,"), who
        proc.stdout.readline()
        proc.stdout.close()
        err = proc.stderr.read()
        assert proc.wait(timeout=600) == 141, (who, err)
        assert err == "", who


# ------------------------------------------------------------------ steady state


def test_steady_state_allocates_only_inside_cv_dnn(cpp_build: Path, standin_model: Path) -> None:
    """Pipeline::process reuses its buffers: the crop, the network input, the tracker and the
    smoother allocate nothing per frame once warm (cv::dnn's forward() itself still does)."""
    probe = cpp_build / "tests" / "asgpose_alloc_probe"
    if not probe.exists():
        pytest.skip("alloc probe not built (sanitizer build)")
    video = shared_path("data", "videos", "facenet-pytorch", "video.mp4")  # several faces
    yunet = committed_path("app", "models", "face_detection_yunet_2023mar.onnx")
    r = subprocess.run([str(probe), str(standin_model), str(yunet), str(video), "12"],
                       capture_output=True, text=True, check=True, timeout=120)
    line = next(x for x in r.stdout.splitlines() if x.startswith("per frame:"))
    parts = dict(p.strip().rsplit(" ", 1) for p in line.split(":", 1)[1].split(","))
    assert float(parts["crop+input"]) == 0.0, line
    assert float(parts["tracker"]) == 0.0, line
    assert float(parts["smoother"]) == 0.0, line


def test_flip_average_parity(cpp_build: Path, tmp_path: Path) -> None:
    """Flip averaging: both clients run the mirrored crop too and agree, with the flag and by
    default for the shipped model (its asgpose.flip_average is 1); --no-flip-average turns it
    off in both, and that moves the angles."""
    video = committed_path("samples", "synth_clip.mp4")
    shipped = committed_path("app", "models", "asgpose_default.onnx")
    d = both(cpp_build, tmp_path, video, shipped, "--flip-average")
    assert max(d["yaw"], d["pitch"], d["roll"]) < ANGLE_TOL
    flipped = tmp_path / "flipped.csv"
    (tmp_path / "py.csv").rename(flipped)
    d = both(cpp_build, tmp_path, video, shipped)  # the model's default
    assert max(d["yaw"], d["pitch"], d["roll"]) < ANGLE_TOL
    assert read_rows(tmp_path / "py.csv") == read_rows(flipped)
    d = both(cpp_build, tmp_path, video, shipped, "--no-flip-average")
    assert max(d["yaw"], d["pitch"], d["roll"]) < ANGLE_TOL
    _, a = read_rows(tmp_path / "py.csv")
    _, b = read_rows(flipped)
    moved = [abs(float(x["yaw"]) - float(y["yaw"])) for x, y in zip(a, b, strict=True)
             if x["yaw"] != ""]
    assert 0.05 < max(moved) < 15.0


# ------------------------------------------------------------------ confidence


def _with_tables(tmp: Path, value: str, size: int = 224, name: str = "q.onnx") -> Path:
    """The stand-in with ``asgpose.confidence_quantiles`` = ``value``."""
    import onnx

    model = _load_standin().build(size)
    entry = model.metadata_props.add()
    entry.key, entry.value = "asgpose.confidence_quantiles", value
    path = tmp / name
    onnx.save(model, str(path))
    return path


def test_confidence_tables_match_python(cpp_build: Path, tmp_path: Path) -> None:
    """empirical_cdf and confidence_of on the same tables and inputs: the same expressions in
    both, so the same doubles up to the norm's last bits; a file without tables: the norm."""
    pytest.importorskip("onnx")
    from asgapp.estimator import confidence_of, confidence_quantiles_from_metadata, empirical_cdf

    norm_q = [-0.5, -0.1, -0.1, -0.1, 0.0, 0.05, 0.3]  # a run of ties, negative values
    yaw_q = [0.0, 2.5, 10.0, 10.0, 31.0, 64.0, 90.0]
    value = json.dumps({"one_minus_norm": norm_q, "abs_yaw": yaw_q, "source": "t", "n": 7})
    model = _with_tables(tmp_path, value)
    q = confidence_quantiles_from_metadata({"asgpose.confidence_quantiles": value})
    rng = np.random.default_rng(5)
    xs = np.r_[norm_q, yaw_q, -1.0, 95.0, rng.uniform(-0.6, 0.4, 30), rng.uniform(0, 95, 30),
               np.add(norm_q[:-1], norm_q[1:]) / 2]
    R = geometry.random_rotations(40, rng)
    mats = R * rng.uniform(0.3, 1.2, (40, 1, 3))
    yaws = rng.uniform(-100, 100, 40)
    f = tmp_path / "conf.txt"
    lines = [f"X {float(x)!r}" for x in xs]
    lines += ["M " + " ".join(repr(float(v)) for v in np.r_[m.reshape(9), y])
              for m, y in zip(mats, yaws, strict=True)]
    f.write_text("\n".join(lines) + "\n")
    io = str(cpp_build / "tests" / "asgpose_confidence_io")
    out = subprocess.run([io, str(model), str(f)], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert len(out) == len(xs) + len(mats)
    got_n = np.array([float(t.split()[1]) for t in out[:len(xs)]])
    got_y = np.array([float(t.split()[3]) for t in out[:len(xs)]])
    np.testing.assert_array_equal(got_n, empirical_cdf(xs, q.one_minus_norm))
    np.testing.assert_array_equal(got_y, empirical_cdf(xs, q.abs_yaw))
    got_c = np.array([float(t.split()[1]) for t in out[len(xs):]])
    want = confidence_of(mats, yaws, q)
    assert ((want > 0) & (want < 1)).mean() > 0.8  # the inputs reach the tables' slopes
    np.testing.assert_allclose(got_c, want, atol=1e-12)
    # Without the key: the mean column norm, as before.
    plain = tmp_path / "plain.onnx"
    import onnx

    onnx.save(_load_standin().build(224), str(plain))
    out = subprocess.run([io, str(plain), str(f)], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0] == "none"
    np.testing.assert_allclose([float(t.split()[1]) for t in out[len(xs):]],
                               np.linalg.norm(mats, axis=-2).mean(-1), atol=1e-12)
    # Every malformed value the Python tests refuse is a model error in C++ too.
    from tests.test_app_estimator import BAD_TABLES

    for k, bad in enumerate(BAD_TABLES):
        r = subprocess.run([io, str(_with_tables(tmp_path, bad, 32, f"bad{k}.onnx")), str(f)],
                           capture_output=True, text=True)
        assert r.returncode == 7 and "asgpose.confidence_quantiles" in r.stderr, (bad, r.stderr)


def _random_boxes(shape: tuple[int, ...], seed: int, n: int = 10) -> list[list[float]]:
    """``n`` square boxes inside a frame of ``shape``, 30-90 % of its short side."""
    h, w = shape[:2]
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(n):
        side = rng.uniform(0.3, 0.9) * min(h, w)
        x0, y0 = rng.uniform(0, w - side), rng.uniform(0, h - side)
        boxes.append([x0, y0, x0 + side, y0 + side])
    return boxes


def test_confidence_parity_with_tables(cpp_build: Path, tmp_path: Path) -> None:
    """A model with tables: the C++ estimator's confidence of a crop is the Python
    runtime's within 1e-4 (the issue's bound), and the CSVs agree to their last digit."""
    pytest.importorskip("onnx")
    import cv2
    from asgapp.estimator import PoseEstimator, postprocess

    video = committed_path("samples", "synth_clip.mp4")
    ok, frame = cv2.VideoCapture(str(video)).read()
    assert ok
    boxes = _random_boxes(frame.shape, 6)
    # Tables spanning this model's scores on these crops: the CDFs' slopes, not their clamps.
    plain = tmp_path / "plain.onnx"
    import onnx

    onnx.save(_load_standin().build(224), str(plain))
    est = PoseEstimator(plain, threads=1)
    from asgpose import crop

    p0 = postprocess(est.infer(np.stack([crop.crop(frame, np.array(b), 224) for b in boxes])))
    k = np.linspace(0, 1, 5)
    value = json.dumps({"one_minus_norm": list(np.quantile(1 - p0.confidence, k)),
                        "abs_yaw": list(np.quantile(np.abs(p0.euler_deg[:, 1]), k))})
    model = _with_tables(tmp_path, value)
    scored = PoseEstimator(model, threads=1)
    diffs, confs = [], []
    for b in boxes:
        prefix = tmp_path / "probe"
        r = subprocess.run([str(cpp_build / "tests" / "asgpose_probe"), str(video), str(model),
                            *(repr(float(v)) for v in b), str(prefix)], check=True,
                           capture_output=True, text=True)
        got = float(next(t for t in r.stdout.splitlines() if t.startswith("conf ")).split()[1])
        # The C++ crop itself: what is compared is the estimator, not the two resamplers.
        c = np.fromfile(f"{prefix}.crop.raw", np.uint8).reshape(1, 224, 224, 3)
        want = postprocess(scored.infer(c), scored.confidence_quantiles).confidence[0]
        diffs.append(abs(got - want))
        confs.append(want)
    assert max(diffs) <= 1e-4, diffs
    assert max(confs) - min(confs) > 0.2, confs  # the scores moved: the tables were used
    d = both(cpp_build, tmp_path, video, model)
    assert d["confidence"] <= 1.5e-4, d["confidence"]  # 1e-4 plus the CSV's rounding (%.4f)


# ------------------------------------------------------------------ the points head


def _points_model(tmp: Path, size: int = 224, tables: dict | None = None,
                  name: str = "points.onnx") -> Path:
    """The C++ stand-in with a random points head (tests/test_points_head.py) and, with
    ``tables``, those confidence tables."""
    import onnx
    from asgexport.onnx_meta import set_metadata
    from asgexport.points import features_tensor, splice

    from tests.test_points_head import _random_head, _shape

    proto = _load_standin().build(size)
    splice(proto, _random_head(16), features_tensor(proto.graph), _shape() * 0.3, "test")
    if tables is not None:
        set_metadata(proto, {"asgpose.confidence_quantiles": json.dumps(tables)})
    path = tmp / name
    onnx.save(proto, str(path))
    return path


def test_points_residual_and_confidence_match_python(cpp_build: Path, tmp_path: Path) -> None:
    """geometry::points_residual on the model's template and the three-table confidence_of:
    the same expressions as Python's, so the same doubles up to rounding; a malformed
    template is a model error in both."""
    pytest.importorskip("onnx")
    from asgapp.estimator import (
        confidence_of,
        confidence_quantiles_from_metadata,
        points_template_from_metadata,
    )
    from asgexport.onnx_meta import read_metadata

    tables = {"one_minus_norm": [-0.5, 0.0, 0.3], "abs_yaw": [0.0, 10.0, 10.0, 90.0],
              "points_residual": [0.0, 0.05, 0.2, 0.6]}
    model = _points_model(tmp_path, 32, tables)
    meta = read_metadata(model)
    X = points_template_from_metadata(meta)
    q = confidence_quantiles_from_metadata(meta)
    rng = np.random.default_rng(7)
    Q = geometry.random_rotations(20, rng)
    exact = np.einsum("nij,kj->nki", Q[:, :2], X) * rng.uniform(0.5, 2, (20, 1, 1))
    pts = np.concatenate([exact, exact + rng.normal(scale=0.05, size=exact.shape),
                          rng.uniform(-1, 1, (20, 21, 2))])
    mats = geometry.random_rotations(30, rng) * rng.uniform(0.3, 1.2, (30, 1, 3))
    yaws, res = rng.uniform(-100, 100, 30), rng.uniform(0, 0.7, 30)
    lines = ["P " + " ".join(repr(float(v)) for v in p.reshape(-1)) for p in pts]
    lines += ["M3 " + " ".join(repr(float(v)) for v in np.r_[m.reshape(9), y, r])
              for m, y, r in zip(mats, yaws, res, strict=True)]
    f = tmp_path / "points.txt"
    f.write_text("\n".join(lines) + "\n")
    io = str(cpp_build / "tests" / "asgpose_confidence_io")
    out = subprocess.run([io, str(model), str(f)], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    got_p = np.array([float(t.split()[1]) for t in out[:len(pts)]])
    want_p = geometry.points_residual(pts, X)
    assert want_p[:20].max() < 1e-9 and want_p[20:].min() > 1e-3
    np.testing.assert_allclose(got_p, want_p, rtol=1e-9, atol=1e-12)
    got_c = np.array([float(t.split()[1]) for t in out[len(pts):]])
    want_c = confidence_of(mats, yaws, q, res)
    assert ((want_c > 0) & (want_c < 1)).mean() > 0.8
    np.testing.assert_allclose(got_c, want_c, atol=1e-12)
    import onnx
    from asgexport.onnx_meta import set_metadata

    from tests.test_points_head import BAD_TEMPLATES

    for k, bad in enumerate(BAD_TEMPLATES):
        proto = onnx.load(str(model))
        set_metadata(proto, {"asgpose.points_template": bad})
        path = tmp_path / f"badt{k}.onnx"
        onnx.save(proto, str(path))
        r = subprocess.run([io, str(path), str(f)], capture_output=True, text=True)
        assert r.returncode == 7 and "asgpose.points_template" in r.stderr, (bad, r.stderr)


def test_points_confidence_parity_with_the_estimator(cpp_build: Path, tmp_path: Path) -> None:
    """A model with a points head and three tables: the C++ estimator's confidence of a crop
    is the Python runtime's within 1e-4, and the two clients' CSVs agree."""
    pytest.importorskip("onnx")
    import cv2
    from asgapp.estimator import PoseEstimator, postprocess

    from asgpose import crop

    video = committed_path("samples", "synth_clip.mp4")
    ok, frame = cv2.VideoCapture(str(video)).read()
    assert ok
    boxes = _random_boxes(frame.shape, 8)
    plain = PoseEstimator(_points_model(tmp_path, name="plain.onnx"), threads=1)
    crops = np.stack([crop.crop(frame, np.array(b), 224) for b in boxes])
    raw, res = plain.infer_scores(crops)
    p0 = postprocess(raw)
    k = np.linspace(0, 1, 5)
    tables = {"one_minus_norm": list(np.quantile(1 - p0.confidence, k)),
              "abs_yaw": list(np.quantile(np.abs(p0.euler_deg[:, 1]), k)),
              "points_residual": list(np.quantile(res, k))}
    model = _points_model(tmp_path, tables=tables)
    for flip in ("0", "1"):
        scored = PoseEstimator(model, threads=1, flip_average=flip == "1")
        diffs, confs = [], []
        for b in boxes:
            prefix = tmp_path / "probe"
            r = subprocess.run([str(cpp_build / "tests" / "asgpose_probe"), str(video),
                                str(model), *(repr(float(v)) for v in b), str(prefix)],
                               check=True, capture_output=True, text=True,
                               env=_env() | {"ASGPOSE_PROBE_FLIP": flip})
            got = float(next(t for t in r.stdout.splitlines()
                             if t.startswith("conf ")).split()[1])
            c = np.fromfile(f"{prefix}.crop.raw", np.uint8).reshape(1, 224, 224, 3)
            raw_c, res_c = scored.infer_scores(c)
            want = postprocess(raw_c, scored.confidence_quantiles, res_c).confidence[0]
            diffs.append(abs(got - want))
            confs.append(want)
        assert max(diffs) <= 1e-4, (flip, diffs)
        assert max(confs) - min(confs) > 0.2, confs
    d = both(cpp_build, tmp_path, video, model)
    assert d["confidence"] <= 1.5e-4, d["confidence"]
