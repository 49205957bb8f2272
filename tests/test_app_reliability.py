"""asgapp never destroys an input, never orphans a worker, and ends every error with one line.

Known answers through the CLI (issue #20): exit codes, inputs byte-identical afterwards, no
temporary file left, no worker process alive after its parent was killed.
"""

from __future__ import annotations

import errno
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
from asgapp.errors import AppError, ExitCode

from tests.app_support import REPO, make_standin_model, run_cli, write_video
from tests.test_app_cli import assert_one_line_error

SAMPLE_CSV = REPO / "samples" / "synth_clip.csv"


@pytest.fixture(scope="module")
def long_clip(tmp_path_factory) -> Path:
    # Flat grey frames: cheap to decode, long enough to still be running when we act.
    frames = [np.full((240, 320, 3), 40 + k, np.uint8) for k in range(8)]
    return write_video(tmp_path_factory.mktemp("long") / "long.avi", frames * 150)


def leftovers(folder: Path) -> list[str]:
    """Hidden (temporary) files in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------ 1. inputs are never outputs


def _same_input_cases(d: Path, noise_video: Path) -> dict[str, tuple[list[str], Path]]:
    """name -> (arguments, the input that must survive), with the files prepared in ``d``."""
    video = d / "x.avi"
    shutil.copy(noise_video, video)
    (d / "link.avi").symlink_to(video.name)
    os.link(video, d / "hard.avi")
    png = d / "a.png"
    cv2.imwrite(str(png), np.full((64, 64, 3), 128, np.uint8))
    shutil.copy(SAMPLE_CSV, d / "p.csv")
    rec = d / "rec"
    rec.mkdir()
    shutil.copy(noise_video, rec / "a.avi")
    shutil.copy(noise_video, rec / "b.avi")
    return {
        "out is the video": (["video", "x.avi", "--out", "x.avi"], video),
        "out is ./video": (["video", "x.avi", "--out", "./x.avi"], video),
        "out is a symlink to it": (["video", "x.avi", "--out", "link.avi"], video),
        "out is a hard link to it": (["video", "x.avi", "--out", "hard.avi"], video),
        "annotate is the video": (["video", "x.avi", "--annotate", "x.avi", "--out", "o.csv"],
                                  video),
        "out is a recording of the folder": (["video", "rec", "--out", "rec/b.avi"],
                                             rec / "b.avi"),
        "out is the image": (["image", "a.png", "--out", "a.png"], png),
        "plot out is its csv": (["plot", "p.csv", "--out", "p.csv"], d / "p.csv"),
    }


CASES = ("out is the video", "out is ./video", "out is a symlink to it",
         "out is a hard link to it", "annotate is the video", "out is a recording of the folder",
         "out is the image", "plot out is its csv")


@pytest.mark.parametrize("case", CASES)
def test_an_output_never_replaces_an_input(model, noise_video, tmp_path, case):
    args, victim = _same_input_cases(tmp_path, noise_video)[case]
    before = victim.read_bytes()
    if args[0] != "plot":
        args += ["--model", str(model)]
    p = run_cli(*args, cwd=tmp_path)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert "would overwrite the input" in p.stderr
    assert victim.read_bytes() == before
    assert not (tmp_path / "o.csv").exists()
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "rec") == []


def test_two_outputs_on_one_file_are_refused(model, noise_video, tmp_path):
    # --out equal to --annotate (here relative and absolute): one would replace the other.
    p = run_cli("video", str(noise_video), "--out", "o.avi", "--annotate", str(tmp_path / "o.avi"),
                "--model", str(model), cwd=tmp_path)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert "two outputs are the same file" in p.stderr
    assert list(tmp_path.iterdir()) == []


def test_distinct_outputs_still_work(model, noise_video, tmp_path):
    p = run_cli("video", str(noise_video), "--out", str(tmp_path / "o.csv"), "--annotate",
                str(tmp_path / "o.avi"), "--model", str(model))
    assert p.returncode == 0, p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["o.avi", "o.csv"]


# ------------------------------------------------------------------ 2. no orphaned worker


def _children(pid: int) -> list[int]:
    kids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            kids.append(int(d))
    return kids


def _alive(pid: int) -> bool:
    """Running, not a zombie (an orphan's new parent may never reap it)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_sigkill_of_batch_stops_its_workers(model, long_clip, tmp_path):
    vids = tmp_path / "in"
    vids.mkdir()
    for name in ("a", "b", "c"):
        shutil.copy(long_clip, vids / f"{name}.avi")
    out = tmp_path / "out"
    kids: list[int] = []
    with open(tmp_path / "stderr.txt", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "asgapp.cli", "batch", str(vids),
                                 "--out-dir", str(out), "--model", str(model), "--workers", "2",
                                 "--threads", "1"], stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 60
        # Both workers are inside a file (each has its temporary CSV open).
        while time.monotonic() < deadline and not (out.is_dir()
                                                   and len(list(out.glob(".*.tmp"))) >= 2):
            time.sleep(0.05)
        assert len(list(out.glob(".*.tmp"))) >= 2, (tmp_path / "stderr.txt").read_text()
        kids = _children(proc.pid)
        assert len(kids) >= 2
        committed = sorted(out.glob("*.csv"))
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    survivors = [k for k in kids if _alive(k)]
    for k in survivors:  # do not leave them running on the test machine
        os.kill(k, signal.SIGKILL)
    assert survivors == [], "workers outlived their killed parent"
    # Nothing was committed after the parent died, and the files in progress were discarded.
    time.sleep(0.5)
    assert sorted(out.glob("*.csv")) == committed
    assert leftovers(out) == [], (tmp_path / "stderr.txt").read_text()


def test_a_worker_whose_parent_is_gone_commits_nothing(monkeypatch, tmp_path):
    from asgapp import batch
    from asgapp.errors import Interrupted
    from asgapp.sinks import CsvSink

    monkeypatch.setattr(batch, "_parent_pid", os.getppid() + 1)  # "re-parented"
    sink = CsvSink(tmp_path / "p.csv", before_commit=batch._check_parent)
    with pytest.raises(Interrupted):
        sink.close()
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(batch, "_parent_pid", os.getppid())
    sink = CsvSink(tmp_path / "p.csv", before_commit=batch._check_parent)
    sink.close()
    assert [x.name for x in tmp_path.iterdir()] == ["p.csv"]


# ------------------------------------------------------------------ 4. stdout that fails


def test_a_closed_stdout_pipe_ends_quietly(model, long_clip, tmp_path):
    # `asgapp video V --annotate a.avi | head -1`: exit 141 (128 + SIGPIPE), no message, and
    # the annotated video keeps the finished frames, as on a signal.
    annotated = tmp_path / "a.avi"
    proc = subprocess.Popen([sys.executable, "-m", "asgapp.cli", "video", str(long_clip),
                             "--model", str(model), "--annotate", str(annotated)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("frame,time_s,")
    rows = [proc.stdout.readline() for _ in range(5)]
    assert [int(r.split(",")[0]) for r in rows] == list(range(5))
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == ExitCode.BROKEN_PIPE, err
    assert err == ""
    assert leftovers(tmp_path) == []
    cap = cv2.VideoCapture(str(annotated))
    count = 0
    while cap.read()[0]:
        count += 1
    assert 5 <= count < 1200


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("command", ["video", "image"])
def test_a_full_stdout_is_an_unwritable_output(model, noise_video, tmp_path, command):
    src = noise_video
    if command == "image":
        src = tmp_path / "a.png"
        cv2.imwrite(str(src), np.full((64, 64, 3), 128, np.uint8))
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "asgapp.cli", command, str(src), "--model",
                            str(model)], stdout=full, stderr=subprocess.PIPE, text=True,
                           timeout=120)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert "cannot write to stdout" in p.stderr


# ------------------------------------------------------------------ 5. a full disk


#: Bytes any file of the CLI may hold under the size limit: less than the CSV header, more
#: than multiprocessing's semaphores (files in /dev/shm) need.
FILE_SIZE_LIMIT = 64


def _no_file_growth() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_SIZE_LIMIT, FILE_SIZE_LIMIT))


@pytest.fixture
def full_disk(tmp_path):
    """(folder, run_cli keywords): writing a CSV in the folder fails on its first line.

    As root, a tiny tmpfs filled up (ENOSPC, the real thing); otherwise a file-size limit on
    the CLI process, below the CSV header's size (EFBIG: the same failed write).
    """
    d = tmp_path / "full"
    d.mkdir()
    mounted = os.geteuid() == 0 and shutil.which("mount") is not None and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)],
        capture_output=True).returncode == 0
    if not mounted:
        yield d, {"preexec_fn": _no_file_growth}
        return
    try:
        fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b"\0" * 4096)
        except OSError as e:
            assert e.errno == errno.ENOSPC
        finally:
            os.close(fd)
        yield d, {}
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.name != "filler")


def test_full_disk_video(model, noise_video, full_disk):
    d, kw = full_disk
    p = run_cli("video", str(noise_video), "--out", str(d / "p.csv"), "--model", str(model), **kw)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert _files(d) == []


def test_full_disk_image(model, full_disk, tmp_path):
    d, kw = full_disk
    img = tmp_path / "a.png"
    cv2.imwrite(str(img), np.full((64, 64, 3), 128, np.uint8))
    p = run_cli("image", str(img), "--out", str(d / "p.csv"), "--model", str(model), **kw)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert _files(d) == []


@pytest.mark.parametrize("workers", ["1", "2"])
def test_full_disk_batch(model, noise_video, full_disk, tmp_path, workers):
    d, kw = full_disk
    vids = tmp_path / "in"
    vids.mkdir()
    shutil.copy(noise_video, vids / "a.avi")
    shutil.copy(noise_video, vids / "b.avi")
    p = run_cli("batch", str(vids), "--out-dir", str(d / "out"), "--model", str(model),
                "--workers", workers, **kw)
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert "0 done" in p.stderr and "2 failed" in p.stderr and "Traceback" not in p.stderr
    assert _files(d) == ["out"]


def test_full_disk_annotated_video(model, noise_video, full_disk, tmp_path):
    # OpenCV's video writers ignore failed writes: the file read back decides.
    d, kw = full_disk
    if kw:
        pytest.skip("needs a really full disk (a tmpfs, as root): the CSV would fail first")
    for ext in (".avi", ".mp4"):
        p = run_cli("video", str(noise_video), "--out", str(tmp_path / "p.csv"), "--annotate",
                    str(d / f"a{ext}"), "--model", str(model))
        assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
        assert _files(d) == []


def test_csv_sink_cleans_up_when_the_header_cannot_be_written(monkeypatch, tmp_path):
    from asgapp import sinks

    real_fdopen = os.fdopen

    class FullDisk:
        def __init__(self, fh):
            self._fh = fh

        def write(self, _text):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self._fh, name)

    monkeypatch.setattr(sinks.os, "fdopen", lambda *a, **k: FullDisk(real_fdopen(*a, **k)))
    with pytest.raises(AppError) as e:
        sinks.CsvSink(tmp_path / "p.csv")
    assert e.value.code == ExitCode.OUTPUT_UNWRITABLE
    assert "No space left on device" in e.value.message
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ 3, 6. model metadata


BAD_METADATA = {
    "negative size": {"asgpose.input_size": "-5"},
    "size not a number": {"asgpose.input_size": "64x"},
    "size contradicts the input": {"asgpose.input_size": "96"},
    "zero std": {"asgpose.std": "0,0,0"},
    "negative std": {"asgpose.std": "0.2,-0.2,0.2"},
    "nan mean": {"asgpose.mean": "nan,0.4,0.4"},
}


@pytest.mark.parametrize("case", sorted(BAD_METADATA))
def test_bad_model_metadata_is_a_model_error(noise_video, tmp_path, case):
    model = make_standin_model(tmp_path / "bad.onnx", metadata_extra=BAD_METADATA[case])
    p = run_cli("video", str(noise_video), "--out", str(tmp_path / "p.csv"), "--model", str(model))
    assert_one_line_error(p, ExitCode.MODEL_INVALID)
    assert "Warning" not in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.onnx"]


GOOD_META = {"asgpose.input_size": "96", "asgpose.mean": "0.5,0.25,0.125",
             "asgpose.std": "0.229,0.224,0.225", "asgpose.color_order": "bgr"}
# The values cpp/tests/test_core.cpp's test_metadata rejects too.
REJECTED = [("asgpose.input_size", v) for v in ("-5", "0", "15", "4097", "96x", "9.6e1", "abc")]
REJECTED += [("asgpose.std", v) for v in ("0,0,0", "0.2,-0.2,0.2", "nan,1,1", "inf,1,1", "1,1",
                                          "1,1,1,", "1,1,1,1", "0.2x,1,1", "1e40,1,1")]
REJECTED += [("asgpose.mean", v) for v in ("nan,0,0", "0,0", "0,0,x")]


@pytest.mark.parametrize("key, value", REJECTED)
def test_metadata_values_rejected_as_the_cpp_client_does(key, value):
    from asgapp.estimator import input_size_from, spec_from

    meta = GOOD_META | {key: value}
    with pytest.raises(AppError) as e:
        input_size_from(meta, ["B", 3, None, None], Path("m.onnx"))
        spec_from(meta, Path("m.onnx"))
    assert e.value.code == ExitCode.MODEL_INVALID


def test_metadata_that_is_accepted():
    from asgapp.estimator import input_size_from, spec_from

    meta = GOOD_META | {"asgpose.input_size": " 112 ", "asgpose.std": "",
                        "asgpose.color_order": "RGB"}
    assert input_size_from(meta, ["B", 3, 112, 112], Path("m.onnx")) == 112
    assert spec_from(meta, Path("m.onnx")).std == (0.229, 0.224, 0.225)  # empty: the default
    no_size = GOOD_META | {"asgpose.input_size": ""}
    assert input_size_from(no_size, ["B", 3, 80, 80], Path("m.onnx")) == 80
    with pytest.raises(AppError, match="no fixed input size"):
        input_size_from(no_size, ["B", 3, "S", "S"], Path("m.onnx"))
    with pytest.raises(AppError, match="contradicts the declared input size 96x96"):
        input_size_from(GOOD_META | {"asgpose.input_size": "112"}, ["B", 3, 96, 96],
                        Path("m.onnx"))


def test_zero_std_with_faces_is_refused_before_any_frame(tmp_path):
    # The report: with faces, std 0 gave NaN inputs, two warnings and a LinAlgError.
    model = make_standin_model(tmp_path / "bad.onnx", metadata_extra={"asgpose.std": "0,0,0"})
    p = run_cli("video", str(REPO / "samples" / "synth_clip.mp4"), "--out",
                str(tmp_path / "p.csv"), "--model", str(model))
    assert_one_line_error(p, ExitCode.MODEL_INVALID)
    assert "asgpose.std" in p.stderr


# ------------------------------------------------------------------ 7. plot on bad CSVs


def _cut_mid_row(text: str) -> str:
    k = len(text) // 2
    while text[k - 1] == "\n" or text[k] == "\n":
        k += 1
    return text[:k]


@pytest.mark.parametrize("damage", ["cut mid-row", "extra field", "nan angle"])
def test_plot_of_a_damaged_csv_is_a_bad_input(tmp_path, damage):
    text = SAMPLE_CSV.read_text()
    lines = text.splitlines()
    if damage == "cut mid-row":
        text = _cut_mid_row(text)
    elif damage == "extra field":
        text = "\n".join([*lines[:5], lines[5] + ",1", *lines[6:]]) + "\n"
    else:
        row = lines[5].split(",")
        assert row[8]  # a face row
        row[8] = "nan"
        text = "\n".join([*lines[:5], ",".join(row), *lines[6:]]) + "\n"
    (tmp_path / "p.csv").write_text(text)
    p = run_cli("plot", str(tmp_path / "p.csv"), "--out", str(tmp_path / "p.png"))
    assert_one_line_error(p, ExitCode.INPUT_UNREADABLE)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.csv"]


def test_plot_of_a_csv_cut_between_rows_still_works(tmp_path):
    text = SAMPLE_CSV.read_text()
    (tmp_path / "p.csv").write_text(text[: text.index("\n", len(text) // 2) + 1])
    p = run_cli("plot", str(tmp_path / "p.csv"), "--out", str(tmp_path / "p.png"))
    assert p.returncode == 0, p.stderr


# ------------------------------------------------------------------ 8. command-line errors


USAGE = {
    "--every 0": ["video", "{noise_video}", "--every", "0"],
    "--max-faces -1": ["video", "{noise_video}", "--max-faces", "-1"],
    "--det-size 7": ["video", "{noise_video}", "--det-size", "7"],
    "--workers 0": ["batch", "{dir}", "--out-dir", "{dir}/out", "--workers", "0"],
    "--threads x": ["image", "{noise_video}", "--threads", "x"],
    "missing argument": ["video"],
    "missing --out-dir": ["batch", "{dir}"],
    "unknown option": ["plot", "{noise_video}", "--colour", "red"],
    "unknown command": ["vidoe", "{noise_video}"],
}


@pytest.mark.parametrize("case", sorted(USAGE))
def test_command_line_errors_are_one_line(noise_video, tmp_path, case):
    args = [a.format(noise_video=noise_video, dir=tmp_path) for a in USAGE[case]]
    p = run_cli(*args)
    assert_one_line_error(p, ExitCode.USAGE)
    assert list(tmp_path.iterdir()) == []


def _without_dac_override() -> None:
    """Root without CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH after exec: file modes bind it."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


@pytest.fixture
def unreadable(model, noise_video, tmp_path):
    """(folder, run_cli keywords) where mode-000 files cannot be read by the CLI.

    Root reads any file; as root the CLI runs without the capabilities that allow it.
    """
    shutil.copy(model, tmp_path / "m.onnx")
    shutil.copy(noise_video, tmp_path / "v.avi")
    kw = {}
    if os.geteuid() == 0:
        kw = {"preexec_fn": _without_dac_override}
        probe = tmp_path / "probe"
        probe.write_text("x")
        probe.chmod(0)
        try:
            r = subprocess.run([sys.executable, "-c", f"open({str(probe)!r}).read()"],
                               capture_output=True, **kw)
        except subprocess.SubprocessError:
            pytest.skip("cannot drop root's file-permission override here")
        probe.unlink()
        if r.returncode == 0:
            pytest.skip("root still reads mode-000 files here")
    return tmp_path, kw


UNREADABLE = {
    # case: (arguments, the file made unreadable, the exit code)
    "image": (["image", "{d}/u.png", "--model", "{d}/m.onnx"], "u.png",
              ExitCode.INPUT_UNREADABLE),
    "plot": (["plot", "{d}/u.csv", "--out", "{d}/u.png"], "u.csv", ExitCode.INPUT_UNREADABLE),
    "video": (["video", "{d}/u.avi", "--model", "{d}/m.onnx"], "u.avi",
              ExitCode.INPUT_UNREADABLE),
    "model": (["video", "{d}/v.avi", "--model", "{d}/u.onnx"], "u.onnx", ExitCode.MODEL_INVALID),
    "batch folder": (["batch", "{d}/u", "--out-dir", "{d}/out", "--model", "{d}/m.onnx"], "u",
                     ExitCode.INPUT_UNREADABLE),
}


@pytest.mark.parametrize("case", sorted(UNREADABLE))
def test_an_unreadable_file_is_an_unreadable_input(unreadable, noise_video, case):
    d, kw = unreadable
    args, name, code = UNREADABLE[case]
    target = d / name
    if name == "u":
        target.mkdir()
    elif name == "u.csv":
        shutil.copy(SAMPLE_CSV, target)
    else:
        shutil.copy(noise_video if name != "u.onnx" else d / "m.onnx", target)
    target.chmod(0)
    p = run_cli(*[a.format(d=d) for a in args], **kw)
    assert_one_line_error(p, code)
    assert "not readable" in p.stderr
