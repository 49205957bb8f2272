"""time_s is the container's timestamp of each frame (variable frame rate video), not
frame / fps: known answers from a file whose frame durations the test writes itself, and from
py-feat's face_noface.mov (30 then 24 fps), whose timestamps ffprobe lists."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from asgapp.sources import frame_time, open_source

from tests.app_support import make_standin_model, run_cli
from tests.conftest import shared_path

#: The MP4 time base OpenCV's writer uses at 30 fps (1/15360 s) and the durations written:
#: 10 frames of 1/24 s, then 10 of 1/40 s. Same total as 20 frames at 30 fps, so the track
#: duration in the header stays right.
VFR_DELTAS = [640] * 10 + [384] * 10
VFR_TIMESCALE = 15360


def vfr_times() -> list[float]:
    """The known answer: frame k's presentation time in seconds."""
    return [sum(VFR_DELTAS[:k]) / VFR_TIMESCALE for k in range(len(VFR_DELTAS))]


def _boxes(data: bytes, start: int, end: int):
    i = start
    while i < end:
        size, kind = struct.unpack(">I4s", data[i:i + 8])
        yield i, size, kind
        i += size


def _box_chain(data: bytes, path: list[str]) -> list[tuple[int, int]]:
    chain, start, end = [], 0, len(data)
    for name in path:
        for off, size, kind in _boxes(data, start, end):
            if kind == name.encode():
                chain.append((off, size))
                start, end = off + 8, off + size
                break
        else:
            raise KeyError(name)
    return chain


def write_vfr_mp4(path: Path, n: int = 20, seed: int = 0) -> Path:
    """An MP4 (mp4v) whose frames last VFR_DELTAS: OpenCV writes it at 30 fps, then the
    sample-to-time table (``stts``) is rewritten. The header still says 30 fps."""
    import cv2

    assert n == len(VFR_DELTAS)
    rng = np.random.default_rng(seed)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (128, 96))
    assert w.isOpened()
    for _ in range(n):
        w.write(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    w.release()
    data = bytearray(path.read_bytes())
    chain = _box_chain(data, ["moov", "trak", "mdia", "minf", "stbl", "stts"])
    mdhd = _box_chain(data, ["moov", "trak", "mdia", "mdhd"])[-1][0]
    assert struct.unpack(">I", data[mdhd + 20:mdhd + 24])[0] == VFR_TIMESCALE
    runs: list[list[int]] = []
    for d in VFR_DELTAS:
        if runs and runs[-1][1] == d:
            runs[-1][0] += 1
        else:
            runs.append([1, d])
    body = struct.pack(">II", 0, len(runs)) + b"".join(struct.pack(">II", c, d) for c, d in runs)
    new = struct.pack(">I4s", 8 + len(body), b"stts") + body
    off, size = chain[-1]
    for o, s in chain[:-1]:  # the enclosing boxes grow by as much
        struct.pack_into(">I", data, o, s + len(new) - size)
    data[off:off + size] = new
    # The writer puts moov after mdat, so no chunk offset moves.
    mdat = next(o for o, _, k in _boxes(data, 0, len(data)) if k == b"mdat")
    assert chain[0][0] > mdat
    path.write_bytes(bytes(data))
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_standin_model(tmp_path_factory.mktemp("model") / "standin.onnx")


def test_frame_time_rule():
    assert frame_time(0.0, None, 1 / 30) == 0.0
    assert frame_time(41.6667, 0.0, 1 / 30) == pytest.approx(0.0416667)
    # Missing (NaN, negative, OpenCV 4.6's 0 after the last packet) or not increasing: the
    # previous time plus the step the caller gives (the interval before).
    assert frame_time(float("nan"), None, 0.04) == 0.0
    assert frame_time(float("nan"), 1.0, 0.04) == pytest.approx(1.04)
    assert frame_time(-5.0, 0.5, 0.05) == pytest.approx(0.55)
    assert frame_time(0.0, 6.277, 0.0416667) == pytest.approx(6.3186667)
    assert frame_time(500.0, 0.5, 0.05) == pytest.approx(0.55)  # equal to the previous
    assert frame_time(400.0, 0.5, 0.05) == pytest.approx(0.55)  # backwards


def test_a_gap_extends_the_current_rate(tmp_path, monkeypatch):
    """Frames without a timestamp (here: every one after the 12th) continue at the interval
    of the two frames before them, the 40 fps part, not at the header's 30 fps."""
    import cv2
    from asgapp import sources

    real = cv2.VideoCapture

    class NoLateTimestamps:
        def __init__(self, *a):
            self.cap, self.n = real(*a), 0

        def read(self):
            self.n += 1
            return self.cap.read()

        def get(self, prop):
            if prop == cv2.CAP_PROP_POS_MSEC and self.n > 12:
                return 0.0
            return self.cap.get(prop)

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(sources.cv2, "VideoCapture", NoLateTimestamps)
    src = open_source(str(write_vfr_mp4(tmp_path / "vfr.mp4")), prefetch=False)
    np.testing.assert_allclose([f.time_s for f in src], vfr_times(), atol=1e-9)


def test_source_gives_the_container_times(tmp_path):
    src = open_source(str(write_vfr_mp4(tmp_path / "vfr.mp4")))
    assert src.fps == 30.0  # what the header says; frame / fps would be wrong
    times = [f.time_s for f in src]
    np.testing.assert_allclose(times, vfr_times(), atol=1e-9)
    assert times[19] - 19 / 30.0 > 0.008


def test_csv_time_s_is_the_container_time(model, tmp_path):
    video = write_vfr_mp4(tmp_path / "vfr.mp4")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(video), "--out", str(out), "--model", str(model), "--threads", "1")
    assert p.returncode == 0, p.stderr
    rows = [line.split(",") for line in out.read_text().splitlines()[1:]]
    assert [r[1] for r in rows] == [f"{t:.4f}" for t in vfr_times()]
    assert rows[10][1] == "0.4167" and rows[11][1] == "0.4417" and rows[19][1] == "0.6417"


def test_folder_times_continue_one_frame_after_the_last(tmp_path):
    folder = tmp_path / "rec"
    folder.mkdir()
    write_vfr_mp4(folder / "a.mp4")
    write_vfr_mp4(folder / "b.mp4", seed=1)
    times = [f.time_s for f in open_source(str(folder))]
    first = vfr_times()
    # One frame after a.mp4's last, as long as the frame before it (1/40 s, not the header's
    # 1/30 s).
    start_b = first[-1] + (first[-1] - first[-2])
    np.testing.assert_allclose(times, first + [start_b + t for t in first], atol=1e-9)


def _face_noface_times() -> list[str]:
    """ffprobe's pts_time of every frame (time base 1/15360): 73 frames at 30 fps, two
    frames at the switch, then 24 fps."""
    ticks = [512 * k for k in range(73)] + [37325, 37535] + [38175 + 640 * j for j in range(94)]
    return [f"{t / 15360:.4f}" for t in ticks]


@pytest.mark.shared
def test_variable_frame_rate_file_known_answers(model, tmp_path):
    video = shared_path("data", "videos", "py-feat", "face_noface.mov")
    out = tmp_path / "p.csv"
    p = run_cli("video", str(video), "--out", str(out), "--model", str(model), "--threads", "1",
                "--det-size", "160", timeout=600)
    assert p.returncode == 0, p.stderr
    by_frame: dict[int, str] = {}
    for line in out.read_text().splitlines()[1:]:
        f = line.split(",")
        by_frame.setdefault(int(f[0]), f[1])
    want = _face_noface_times()
    assert [by_frame[k] for k in sorted(by_frame)] == want
    # The frame: 74 / 26.398 (the header's average rate) = 2.8033 s.
    assert by_frame[74] == "2.4437"
    if shutil.which("ffprobe"):
        r = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries",
                            "frame=pts_time", "-of", "csv=p=0", str(video)],
                           capture_output=True, text=True, check=True)
        # One line per frame; the first may carry an empty side-data field ("0.000000,").
        probed = [f"{float(x.split(',')[0]):.4f}" for x in r.stdout.split()]
        assert probed == want
