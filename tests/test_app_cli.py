"""asgapp end to end through the CLI: CSV schema and order, bad input, interruption, batch."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from asgapp.detector import SCORE_THRESHOLD
from asgapp.errors import AppError, ExitCode
from asgapp.sinks import COLUMNS

from tests.app_support import make_standin_model, run_cli, write_video
from tests.conftest import shared_path


def read(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def assert_one_line_error(p: subprocess.CompletedProcess, code: int) -> None:
    assert p.returncode == code, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("asgapp: error: ")
    assert "Traceback" not in p.stderr


def check_schema(header: list[str], rows: list[list[str]]) -> None:
    assert tuple(header) == COLUMNS
    assert all(len(r) == len(COLUMNS) for r in rows)
    keys = [(int(r[0]), int(r[2]) if r[2] else -1) for r in rows]
    assert keys == sorted(keys), "rows must be ordered by frame, then face_id"
    assert len(set(keys)) == len(keys)
    col = {c: k for k, c in enumerate(COLUMNS)}
    for r in rows:
        if r[2]:
            R = np.array([float(v) for v in r[11:20]]).reshape(3, 3)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-5)
            assert float(r[20]) > 0 and SCORE_THRESHOLD <= float(r[7]) <= 1.0
            # Schema 2: the nose near the box (a profile's can stick out a little); the head
            # in front of the camera.
            x, y, w, h = (float(r[col[c]]) for c in "xywh")
            nx, ny = float(r[col["nose_x"]]), float(r[col["nose_y"]])
            assert x - w / 4 <= nx <= x + 1.25 * w and y - h / 4 <= ny <= y + 1.25 * h
            assert float(r[col["pos_z"]]) > 0
        else:
            assert all(v == "" for v in r[3:])


def test_a_missing_default_model_is_one_line(noise_video, tmp_path):
    # A broken installation (the packaged model file deleted), simulated with a copy of the
    # package without it: the runtime imports asgapp from PYTHONPATH first.
    import asgapp

    pkg = tmp_path / "site" / "asgapp"
    shutil.copytree(Path(asgapp.__file__).parent, pkg,
                    ignore=shutil.ignore_patterns("asgpose_default*.onnx", "__pycache__"))
    env = {"PYTHONPATH": f"{tmp_path / 'site'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    p = run_cli("video", str(noise_video), "--out", str(tmp_path / "p.csv"), env=env)
    assert_one_line_error(p, ExitCode.NO_MODEL)
    assert "the default model is missing from this installation; pass --model PATH" in p.stderr
    assert not (tmp_path / "p.csv").exists()


def test_precision_picks_the_shipped_file(monkeypatch, tmp_path):
    from asgapp import ortsession, runner
    from asgapp.estimator import default_model_path

    fp32, int8 = default_model_path(), default_model_path(int8=True)
    if not (fp32.is_file() and int8.is_file()):
        pytest.fail(f"the shipped models are missing: {fp32}, {int8}")
    for has_dot, auto in ((True, int8), (False, fp32)):
        monkeypatch.setattr(ortsession, "cpu_has_int8_dot", lambda f=None, v=has_dot: v)
        assert runner.resolve_model(None) == auto
        assert runner.resolve_model(None, "fp32") == fp32
        assert runner.resolve_model(None, "int8") == int8
    given = tmp_path / "m.onnx"
    given.write_bytes(b"x")
    assert runner.resolve_model(given) == given
    for bad in ((given, "int8"), (None, "fp16")):
        with pytest.raises(AppError) as e:
            runner.resolve_model(*bad)
        assert e.value.code == ExitCode.USAGE and "\n" not in e.value.message


def test_cpu_flags_for_int8(tmp_path):
    from asgapp.ortsession import cpu_flags, cpu_has_int8_dot

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_vnni\n"
                    "processor\t: 1\nflags\t\t: fpu\n")
    assert cpu_flags(str(info)) == {"fpu", "avx2", "avx512f", "avx512_vnni"}
    assert cpu_has_int8_dot(cpu_flags(str(info)))
    assert not cpu_has_int8_dot(frozenset({"avx2", "fma"}))  # Zen 3: no VNNI
    assert cpu_has_int8_dot(frozenset({"amx_int8"})) and cpu_has_int8_dot(frozenset({"avx_vnni"}))
    assert cpu_flags(str(tmp_path / "absent")) == frozenset()


def test_the_shipped_model_is_the_default(noise_video, tmp_path):
    from asgapp.estimator import default_model_path

    if not default_model_path().is_file():
        pytest.fail(f"no shipped model at {default_model_path()}")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(noise_video), "--out", str(out))
    assert p.returncode == 0, p.stderr
    header, rows = read(out)
    check_schema(header, rows)
    assert len(rows) == 20


def test_frames_without_faces_are_empty_rows(model, noise_video, tmp_path):
    out = tmp_path / "p.csv"
    p = run_cli("video", str(noise_video), "--out", str(out), "--model", str(model))
    assert p.returncode == 0, p.stderr
    header, rows = read(out)
    check_schema(header, rows)
    assert [int(r[0]) for r in rows] == list(range(20))
    assert all(r[2] == "" for r in rows)
    assert float(rows[5][1]) == pytest.approx(5 / 25)
    assert "20 frames, 0 faces" in p.stderr
    # Nothing but the output is left in the folder (the temporary file was renamed).
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.csv"]


@pytest.mark.shared
def test_no_face_video(model, tmp_path):
    src = shared_path("data", "videos", "py-feat", "no_face.mp4")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(src), "--out", str(out), "--model", str(model), "--det-size", "320")
    assert p.returncode == 0, p.stderr
    header, rows = read(out)
    check_schema(header, rows)
    # 95 frames decode (the header says 98): every one is a row, none has a face.
    assert [int(r[0]) for r in rows] == list(range(95))
    assert all(r[2] == "" for r in rows)


@pytest.mark.shared
@pytest.mark.slow
def test_multi_face_ids_are_stable(model, tmp_path):
    src = shared_path("data", "videos", "facenet-pytorch", "video.mp4")
    cap = cv2.VideoCapture(str(src))
    frames = [cap.read()[1] for _ in range(20)]
    clip = write_video(tmp_path / "crowd.avi", frames, fps=25)
    out = tmp_path / "p.csv"
    annotated = tmp_path / "a.mp4"
    p = run_cli("video", str(clip), "--out", str(out), "--model", str(model), "--annotate",
                str(annotated))
    assert p.returncode == 0, p.stderr
    header, rows = read(out)
    check_schema(header, rows)
    by_frame: dict[int, dict[int, np.ndarray]] = {}
    for r in rows:
        assert r[2], "every frame of this clip has faces"
        by_frame.setdefault(int(r[0]), {})[int(r[2])] = np.array([float(v) for v in r[3:7]])
    assert sorted(by_frame) == list(range(20))
    assert max(len(v) for v in by_frame.values()) >= 4
    # An id seen in consecutive frames belongs to the same face: its box moves little.
    jumps = []
    for f in range(19):
        for fid, b in by_frame[f].items():
            if fid in by_frame[f + 1]:
                b2 = by_frame[f + 1][fid]
                jumps.append(np.abs(b2[:2] - b[:2]).max() / max(b[2], b[3]))
    assert len(jumps) > 50 and max(jumps) < 0.5
    # Most faces keep one id all along: few ids in total relative to faces per frame.
    ids = {fid for v in by_frame.values() for fid in v}
    assert len(ids) <= 2 * max(len(v) for v in by_frame.values())
    cap = cv2.VideoCapture(str(annotated))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 20


@pytest.mark.shared
def test_image_command(model, tmp_path):
    imgs = [shared_path("data", "faces", "scikit-image", "astronaut.png"),
            shared_path("data", "faces", "matplotlib", "grace_hopper.jpg")]
    out = tmp_path / "img.csv"
    p = run_cli("image", *map(str, imgs), "--out", str(out), "--model", str(model))
    assert p.returncode == 0, p.stderr
    header, rows = read(out)
    assert header[0] == "image"
    check_schema(header[1:], [r[1:] for r in rows])
    assert [Path(r[0]).name for r in rows] == ["astronaut.png", "grace_hopper.jpg"]


@pytest.fixture(scope="module")
def bad(tmp_path_factory, model) -> dict[str, str]:
    d = tmp_path_factory.mktemp("bad")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (120, 160, 3), dtype=np.uint8) for _ in range(60)]
    full = write_video(d / "full.avi", frames)
    data = full.read_bytes()
    (d / "half.avi").write_bytes(data[: len(data) // 2])
    zero = cv2.VideoWriter(str(d / "zero.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    zero.release()
    (d / "text.mp4").write_text("not a video\n")
    (d / "broken.onnx").write_bytes(b"\x08\x07garbage")
    make_standin_model(d / "wrong.onnx", output_name="rotation")
    return {"dir": str(d), "model": str(model)}


BAD_CASES = {
    "missing file": (["video", "{dir}/missing.mp4"], ExitCode.INPUT_UNREADABLE),
    "not a video": (["video", "{dir}/text.mp4"], ExitCode.INPUT_UNREADABLE),
    "truncated": (["video", "{dir}/half.avi"], ExitCode.INPUT_CORRUPT),
    "zero frames": (["video", "{dir}/zero.avi"], ExitCode.INPUT_EMPTY),
    "unsupported url": (["video", "ftp://example.com/a.mp4"], ExitCode.UNSUPPORTED_URL),
    "stream down": (["video", "rtsp://127.0.0.1:1/none"], ExitCode.INPUT_UNREADABLE),
    "no camera": (["webcam", "--device", "99"], ExitCode.INPUT_UNREADABLE),
    "broken model": (["video", "{dir}/full.avi", "--model", "{dir}/broken.onnx"],
                     ExitCode.MODEL_INVALID),
    "wrong model": (["video", "{dir}/full.avi", "--model", "{dir}/wrong.onnx"],
                    ExitCode.MODEL_INVALID),
    "missing model": (["video", "{dir}/full.avi", "--model", "{dir}/none.onnx"],
                      ExitCode.MODEL_INVALID),
    "no output folder": (["video", "{dir}/full.avi", "--out", "{dir}/nodir/o.csv"],
                         ExitCode.OUTPUT_UNWRITABLE),
    "output is a folder": (["video", "{dir}/full.avi", "--out", "{dir}"],
                           ExitCode.OUTPUT_UNWRITABLE),
    "bad image": (["image", "{dir}/text.mp4"], ExitCode.INPUT_UNREADABLE),
    "bad plot input": (["plot", "{dir}/text.mp4", "--out", "{dir}/x.png"],
                       ExitCode.INPUT_UNREADABLE),
}


def test_bad_input_codes_are_distinct():
    codes = {int(c) for _, c in BAD_CASES.values()}
    assert codes == {3, 4, 5, 6, 7, 9}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_is_one_line_with_its_code(bad, case):
    args, code = BAD_CASES[case]
    args = [a.format(**bad) for a in args]
    if "--out" not in args and args[0] != "plot":
        args += ["--out", f"{bad['dir']}/o.csv"]
    if "--model" not in args and args[0] != "plot":
        args += ["--model", bad["model"]]
    p = run_cli(*args)
    assert_one_line_error(p, code)
    # Failed runs leave no output and no temporary file behind.
    d = Path(bad["dir"])
    assert not (d / "o.csv").exists()
    assert not [x for x in d.iterdir() if x.name.startswith(".")]


def test_output_under_a_regular_file_is_unwritable(model, noise_video, tmp_path):
    # Unlike permission bits, this holds for root too (CI runs as root).
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    p = run_cli("video", str(noise_video), "--out", str(blocker / "p.csv"), "--model", str(model))
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_output_folder(model, noise_video, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        p = run_cli("video", str(noise_video), "--out", str(ro / "p.csv"), "--model", str(model))
        assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, ExitCode.INTERRUPTED),
                                       (signal.SIGTERM, ExitCode.TERMINATED)])
def test_interruption_keeps_whole_frames(model, tmp_path, sig, code):
    # Flat grey frames: cheap to write and decode, long enough to interrupt.
    frames = [np.full((240, 320, 3), 40 + k, np.uint8) for k in range(8)]
    src = write_video(tmp_path / "long.avi", frames * 150)
    out = tmp_path / "p.csv"
    annotated = tmp_path / "a.avi"
    proc = subprocess.Popen([sys.executable, "-m", "asgapp.cli", "video", str(src), "--out",
                             str(out), "--model", str(model), "--threads", "1", "--annotate",
                             str(annotated)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        tmps = list(tmp_path.glob(".p.csv.*"))
        if tmps and tmps[0].read_text().count("\n") > 5:
            break
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    header, rows = read(out)
    check_schema(header, rows)
    n = len(rows)
    assert 5 <= n < 1200
    assert [int(r[0]) for r in rows] == list(range(n))
    assert not list(tmp_path.glob(".p.csv.*")) and not list(tmp_path.glob(".a.avi.*"))
    # The annotated video is closed properly too (the signal may fall between the two sinks).
    cap = cv2.VideoCapture(str(annotated))
    count = 0
    while cap.read()[0]:
        count += 1
    assert n - 1 <= count <= n


def test_batch_resumes(model, tmp_path):
    rng = np.random.default_rng(2)
    vids = tmp_path / "in"
    vids.mkdir()
    for name in ("a", "b"):
        write_video(vids / f"{name}.avi",
                    [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(6)])
    (vids / "c.avi").write_text("broken")
    (vids / "notes.txt").write_text("ignored")
    out = tmp_path / "out"
    p = run_cli("batch", str(vids), "--out-dir", str(out), "--model", str(model))
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert sorted(x.name for x in out.iterdir()) == ["a.csv", "b.csv"]
    assert "2 done, 0 skipped" in p.stderr and "1 failed" in p.stderr
    mtime = (out / "a.csv").stat().st_mtime_ns
    (out / "b.csv").unlink()
    (vids / "c.avi").unlink()
    p = run_cli("batch", str(vids), "--out-dir", str(out), "--model", str(model), "--workers", "2")
    assert p.returncode == 0, p.stderr
    assert "1 done, 1 skipped" in p.stderr
    assert (out / "a.csv").stat().st_mtime_ns == mtime
    header, rows = read(out / "b.csv")
    check_schema(header, rows)
    assert len(rows) == 6


def test_batch_api_returns_a_summary(model, tmp_path):
    """``batch.prepare`` + ``batch.run``, what the CLI calls, in this process."""
    from asgapp import batch
    from asgapp.runner import Options

    rng = np.random.default_rng(3)
    vids = tmp_path / "in"
    vids.mkdir()
    write_video(vids / "a.avi", [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
                                 for _ in range(5)])
    (vids / "c.avi").write_text("broken")
    opts = Options(model=model, threads=1)
    seen = []
    s = batch.run(batch.prepare(vids, tmp_path / "out"), opts, on_file=seen.append)
    assert (s.files, s.done, s.skipped, s.frames) == (2, 1, 0, 5) and s.fps > 0
    assert [f.name for f in s.failures] == ["c.avi"] and s.failures[0].code > 0
    assert sorted(r.name for r in seen) == ["a.avi", "c.avi"]
    assert "2 files: 1 done, 0 skipped (finished before), 1 failed; 5 frames" in s.line()
    again = batch.run(batch.prepare(vids, tmp_path / "out"), opts)
    assert (again.done, again.skipped, len(again.failures)) == (0, 1, 1)


def test_plot_writes_png(model, noise_video, tmp_path):
    csv_path = tmp_path / "p.csv"
    lines = [",".join(COLUMNS)]
    for f in range(30):
        for fid in (1, 2):
            if fid == 2 and 10 <= f < 15:
                continue
            yaw, pitch, roll = 30 * np.sin(f / 5) * (1 if fid == 1 else -1), 5.0, -3.0
            lines.append(f"{f},{f / 25:.4f},{fid},0,0,10,10,0.9,{yaw:.3f},{pitch},{roll},"
                         + ",".join(["0"] * (len(COLUMNS) - 12)) + ",0.9")
    lines.append(f"30,{30 / 25:.4f}" + "," * (len(COLUMNS) - 2))
    csv_path.write_text("\n".join(lines) + "\n")
    png = tmp_path / "plot.png"
    p = run_cli("plot", str(csv_path), "--out", str(png))
    assert p.returncode == 0, p.stderr
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 800
    # Both faces' colours are drawn.
    from asgapp.plot import PALETTE

    for color in PALETTE[:2]:
        assert np.any(np.all(img == np.array(color, np.uint8), axis=-1))


def _batch_writing(model: Path, tmp_path: Path, names: tuple[str, ...]
                   ) -> tuple[subprocess.Popen, Path]:
    """A 2-worker ``asgapp batch`` of 1,200-frame clips ``names``, once a worker writes its
    temporary table. -> (the process, its output folder)."""
    vids = tmp_path / "in"
    vids.mkdir()
    frames = [np.full((240, 320, 3), 40 + k, np.uint8) for k in range(8)]
    for name in names:
        write_video(vids / f"{name}.avi", frames * 150)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "asgapp.cli", "batch", str(vids), "--out-dir",
                             str(out), "--model", str(model), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out.is_dir() and list(out.glob(".*.tmp"))):
        time.sleep(0.05)
    return proc, out


def _stacks_of_hung(proc: subprocess.Popen) -> str:
    """Every thread's stack of a hung batch and of its workers (SIGUSR1: asgapp.batch's
    dump_stacks_on_sigusr1), then the processes killed; -> their stderr."""
    pids = [proc.pid]
    try:  # the workers: the parent's children (Linux)
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            pids += [int(c) for c in (task / "children").read_text().split()]
    except OSError:
        pass
    for pid in pids:
        try:
            os.kill(pid, signal.SIGUSR1)
        except OSError:
            pass
    time.sleep(2.0)
    for pid in pids[1:]:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    proc.kill()
    return proc.communicate()[1]


@pytest.mark.slow
def test_batch_interrupt_stops_workers_and_leaves_no_partial_file(model, tmp_path):
    proc, out = _batch_writing(model, tmp_path, ("a", "b", "c"))
    proc.send_signal(signal.SIGINT)
    # The pool must stop: no hang waiting for workers.
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("the interrupted batch did not end in 30 s; where it waited:\n"
                    + _stacks_of_hung(proc)[-6000:])
    assert proc.returncode == ExitCode.INTERRUPTED, err
    assert "Traceback" not in err
    assert not list(out.glob(".*")), "a worker left its temporary CSV"
    for p in out.glob("*.csv"):
        header, rows = read(p)
        check_schema(header, rows)
        assert len(rows) == 1200


@pytest.mark.slow
def test_a_running_batch_prints_its_stacks_on_sigusr1(model, tmp_path):
    """The diagnosis of a batch that does not stop: SIGUSR1 prints every thread's stack of
    the parent and of each pool worker (on the batch's stderr), and the run goes on."""
    proc, out = _batch_writing(model, tmp_path, ("a", "b"))
    err = _stacks_of_hung(proc)
    # One dump per process: the parent in run(), each worker in its task.
    assert err.count("Current thread") >= 2, err[-3000:]
    assert "app/batch.py" in err and "in run" in err and "in work" in err, err[-3000:]


def test_version_and_help_stand_alone():
    import asgapp

    p = run_cli("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"asgapp {asgapp.__version__}"
    # The wheel ships no docs/: the help says what it needs itself.
    for args in (["--help"], ["video", "--help"]):
        p = run_cli(*args)
        assert p.returncode == 0, p.stderr
        assert "docs/" not in p.stdout
    assert "Exit codes: 0 success" in run_cli("--help").stdout


@pytest.mark.parametrize("args", [["--provider", "nosuch"], ["--provider", "cpu,nosuch"],
                                  ["--providers", "cpu,nosuch"],
                                  ["--fov", "0"], ["--fov", "180"], ["--focal-px", "0"]])
def test_bad_provider_or_camera_is_a_usage_error(model, noise_video, tmp_path, args):
    out = tmp_path / "p.csv"
    p = run_cli("video", str(noise_video), "--out", str(out), "--model", str(model), *args)
    assert_one_line_error(p, ExitCode.USAGE)
    assert not out.exists()
    if args[0].startswith("--provider"):
        assert "not available in this onnxruntime" in p.stderr


@pytest.fixture(scope="module")
def clip_still(tmp_path_factory) -> Path:
    from tests.conftest import committed_path

    ok, img = cv2.VideoCapture(str(committed_path("samples", "synth_clip.mp4"))).read()
    p = tmp_path_factory.mktemp("still") / "still.png"
    cv2.imwrite(str(p), img)
    return p


def test_provider_and_focal_length(model, clip_still, tmp_path):
    """--provider cpu is the default made explicit; the head position scales with the focal
    length (z = f * FACE_HEIGHT_M / h), and --fov 60 is the default."""
    from asgapp.camera import FACE_HEIGHT_M

    rows = {}
    for name, args in {"default": [], "cpu": ["--provider", "cpu"], "fov": ["--fov", "60"],
                       "focal": ["--focal-px", "800"]}.items():
        out = tmp_path / f"{name}.csv"
        p = run_cli("image", str(clip_still), "--out", str(out), "--model", str(model), *args)
        assert p.returncode == 0, p.stderr
        with open(out, newline="") as fh:
            rows[name] = list(csv.DictReader(fh))
    assert rows["cpu"] == rows["default"] == rows["fov"]
    for r in rows["focal"]:
        assert float(r["pos_z"]) == pytest.approx(800 * FACE_HEIGHT_M / float(r["h"]), rel=1e-3)
    f60 = 320 / np.tan(np.radians(30))
    for a, b in zip(rows["default"], rows["focal"], strict=True):
        assert float(b["pos_z"]) / float(a["pos_z"]) == pytest.approx(800 / f60, rel=2e-3)


def test_annotated_video_codecs(model, tmp_path):
    """Each extension gets the first codec of its list this OpenCV writes; the summary names
    it; the file reads back with every frame."""
    from asgapp.annotate import CODECS

    rng = np.random.default_rng(5)
    src = write_video(tmp_path / "in.avi", [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
                                            for _ in range(8)])
    for ext in (".mp4", ".webm", ".avi"):
        video = tmp_path / f"a{ext}"
        p = run_cli("video", str(src), "--out", str(tmp_path / "p.csv"), "--model", str(model),
                    "--annotate", str(video))
        assert p.returncode == 0, p.stderr
        codec = p.stderr.strip().rsplit("(", 1)[-1].rstrip(")")
        assert codec in CODECS[ext], p.stderr
        cap = cv2.VideoCapture(str(video))
        n = 0
        while cap.read()[0]:
            n += 1
        assert n == 8, ext


def test_codec_fallback(tmp_path):
    """A codec the build lacks is skipped, silently, for the next one; none at all is None."""
    from asgapp.annotate import open_writer

    w, codec = open_writer(tmp_path / "x.avi", ("QQQQ", "MJPG"), 25.0, (64, 48))
    assert codec == "MJPG" and w is not None and w.isOpened()
    w.release()
    assert open_writer(tmp_path / "y.avi", ("QQQQ",), 25.0, (64, 48)) == (None, "")


def test_plot_legend_wraps_past_a_row(tmp_path):
    """Twenty faces: twenty distinct colours, each drawn; the legend wraps onto more rows
    instead of printing entries 9 and up over the first eight."""
    from asgapp.plot import color_for, render

    series = {fid: {"frame": np.arange(5.0), "t": np.arange(5.0) / 10, "yaw": np.full(5, fid),
                    "pitch": np.zeros(5), "roll": np.zeros(5)} for fid in range(1, 21)}
    img = render(series)
    colors = [color_for(k) for k in range(20)]
    assert len(set(colors)) == 20
    assert img.shape[0] > render({1: series[1]}).shape[0]  # a taller header for more rows
    for c in colors:
        assert np.any(np.all(img == np.array(c, np.uint8), axis=-1)), c


def test_labels_of_a_crowd_do_not_overlap():
    """Faces side by side whose labels would overprint: each label finds its own place."""
    from asgapp.annotate import _label_origin

    taken: list[tuple[int, int, int, int]] = []
    size, baseline = (120, 14), 5
    for x0 in (100, 130, 160, 190):  # boxes 30 px apart, labels 120 px wide
        _label_origin(x0, 200, 260, size, baseline, taken, (480, 640, 3))
    assert len(taken) == 4
    for i, a in enumerate(taken):
        for b in taken[:i]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)
