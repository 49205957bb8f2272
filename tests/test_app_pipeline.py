"""Pipeline composition with fake parts: detection every N, detect-ahead, sink policy."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from asgapp import runner
from asgapp.errors import AppError, ExitCode, Interrupted
from asgapp.pipeline import Pipeline
from asgapp.sinks import CsvSink, Sink, read_csv
from asgapp.sources import Frame
from asgapp.tracker import IoUTracker

from asgpose import geometry


class FakeDetector:
    """One face at x = 10 + frame number, plus a second face from frame 3 on."""

    def __init__(self):
        self.calls = []

    def __call__(self, img):
        k = int(img[0, 0, 0])
        self.calls.append(k)
        boxes = [[10 + k, 10, 50 + k, 50]]
        if k >= 3:
            boxes.append([100, 10, 140, 50])
        return SimpleNamespace(boxes=np.array(boxes, float), scores=np.linspace(0.9, 0.8,
                                                                                  len(boxes)))


def fake_estimator(img, boxes):
    yaw = np.asarray(boxes)[:, 0]  # the pose "is" the box x: checks box/pose pairing
    R = geometry.euler_deg_to_matrix(np.stack([np.zeros_like(yaw), yaw, np.zeros_like(yaw)], 1))
    return SimpleNamespace(R=R, euler_deg=geometry.matrix_to_euler_deg(R),
                           confidence=np.ones(len(boxes)))


def frames(n: int, fail_at: int | None = None):
    for k in range(n):
        if k == fail_at:
            raise AppError(ExitCode.INPUT_CORRUPT, "boom")
        yield Frame(k, k / 10, np.full((60, 160, 3), k, np.uint8))


class ListSink(Sink):
    def __init__(self, partial=False):
        self.results, self.closed, self.aborted = [], False, False
        self.partial = partial

    def write(self, res):
        self.results.append(res)

    def close(self):
        self.closed = True

    def abort(self):
        self.aborted = True


def run_owned(sinks, source, ahead=False):
    """``asgapp.runner.run`` on the fake parts: the sinks' owner, as every command uses it."""
    opts = runner.Options(model=Path("unused.onnx"), detect_ahead=ahead)
    return runner.run(opts, (FakeDetector(), fake_estimator), source, sinks)


def run(every=1, ahead=False, n=8):
    det, sink = FakeDetector(), ListSink()
    pipe = Pipeline(det, fake_estimator, IoUTracker(), None, [sink], detect_every=every,
                    detect_ahead=ahead)
    stats = pipe.run(frames(n))
    return det, sink, stats


def test_detection_every_n_holds_boxes_and_poses_every_frame():
    det, sink, stats = run(every=3)
    assert det.calls == [0, 3, 6]
    assert [r.index for r in sink.results] == list(range(8))
    assert stats.frames == 8 and stats.detected_frames == 3
    # Frames 1, 2 reuse frame 0's box; pose still computed from that box.
    assert sink.results[2].boxes[0, 0] == 10
    assert sink.results[2].euler_deg[0, 1] == pytest.approx(10)
    assert sink.results[4].face_ids.tolist() == [1, 2]
    # The pipeline only writes: committing is the owner's.
    assert not sink.closed and not sink.aborted


def test_detect_ahead_gives_identical_results():
    _, a, _ = run(ahead=False)
    _, b, _ = run(ahead=True)
    for x, y in zip(a.results, b.results, strict=True):
        assert x.face_ids.tolist() == y.face_ids.tolist()
        assert np.array_equal(x.boxes, y.boxes) and np.array_equal(x.R, y.R)


def test_max_faces_keeps_the_best():
    sink = ListSink()
    Pipeline(FakeDetector(), fake_estimator, IoUTracker(), None, [sink], max_faces=1).run(
        frames(6))
    assert all(len(r) == 1 for r in sink.results)


@pytest.mark.parametrize("ahead", [False, True])
def test_errors_abort_sinks_and_interrupts_keep_them(tmp_path, ahead):
    sink = ListSink(partial=True)
    with pytest.raises(AppError):
        run_owned([lambda: sink], frames(8, fail_at=4), ahead)
    assert sink.aborted and not sink.closed

    def interrupted():
        yield from frames(3)
        raise Interrupted(2)

    kept, dropped = ListSink(partial=True), ListSink()
    with pytest.raises(Interrupted):
        run_owned([lambda: kept, lambda: dropped], interrupted(), ahead)
    assert kept.closed and not kept.aborted and dropped.aborted and not dropped.closed

    out = tmp_path / "p.csv"
    with pytest.raises(Interrupted):
        run_owned([partial(CsvSink, out, partial=True)], interrupted(), ahead)
    header, rows = read_csv(out)
    assert [r["frame"] for r in rows] == ["0", "1", "2"]
    assert float(rows[1]["yaw"]) == pytest.approx(11.0, abs=1e-3)
    with pytest.raises(Interrupted):
        run_owned([partial(CsvSink, tmp_path / "q.csv")], interrupted(), ahead)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]


def test_a_sink_that_cannot_open_discards_the_ones_before_it(tmp_path):
    first = ListSink(partial=True)

    def unwritable():
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, "no")

    with pytest.raises(AppError):
        run_owned([lambda: first, unwritable], frames(3))
    assert first.aborted and not first.closed and first.results == []


def test_a_clean_end_commits_every_sink(tmp_path):
    a, b = ListSink(), ListSink()
    stats = run_owned([lambda: a, lambda: b], frames(4))
    assert a.closed and b.closed and not (a.aborted or b.aborted)
    assert stats.frames == 4 and len(a.results) == 4


def test_csv_sink_as_a_context_manager(tmp_path):
    with CsvSink(tmp_path / "ok.csv") as sink:
        pass
    assert sink.frames == 0 and (tmp_path / "ok.csv").is_file()
    with pytest.raises(RuntimeError), CsvSink(tmp_path / "bad.csv"):
        raise RuntimeError("boom")
    with pytest.raises(Interrupted), CsvSink(tmp_path / "cut.csv", partial=True):
        raise Interrupted(15)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.csv", "ok.csv"]


def test_session_threads_split_the_cores_between_detection_and_pose(monkeypatch):
    from asgapp import runner

    monkeypatch.setattr(runner, "usable_cpus", lambda: 2)
    assert runner.session_threads(0, detect_ahead=True) == 1
    assert runner.session_threads(0, detect_ahead=False) == 0  # onnxruntime's default
    assert runner.session_threads(3, detect_ahead=True) == 3  # as given
    monkeypatch.setattr(runner, "usable_cpus", lambda: 1)
    assert runner.session_threads(0, detect_ahead=True) == 1
    monkeypatch.setattr(runner, "usable_cpus", lambda: 16)
    assert runner.session_threads(0, detect_ahead=True) == 8
