"""Detection on a budget (asgapp.roi): regions around the tracked faces, the full-frame
schedule and its triggers, the region's mapping back to frame pixels, the options, and the
measurement script on a tiny input."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from asgapp import detector as D
from asgapp.errors import AppError, ExitCode
from asgapp.pipeline import Pipeline
from asgapp.roi import RoiDetection, RoiSettings, region_box
from asgapp.sources import Frame
from asgapp.tracker import IoUTracker

from tests.app_support import REPO, make_standin_model, run_cli, write_video
from tests.conftest import committed_path, load_script


def dets(boxes, scores=None) -> D.Detections:
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    s = np.full(len(b), 0.9) if scores is None else np.asarray(scores, np.float64)
    return D.Detections(b, s, np.zeros((len(b), 5, 2)))


class FakeDetector:
    """One face at x = 10 + frame number; a second from frame 3 on (until frame ``until``).
    ``detect_region`` returns the faces whose box lies inside the region; ``lose`` / ``low``
    (frame numbers): the region finds nothing / scores 0.65 there."""

    def __init__(self, lose=(), low=(), until=None):
        self.full, self.regions = [], []
        self.lose, self.low = set(lose), set(low)
        self.until = until
        # 160x64 padded frames: a 32-px region costs 1/10 of the full frame.
        self.det_size = 640

    def faces(self, img):
        k = int(img[0, 0, 0])
        boxes = [[10 + k, 10, 50 + k, 50]]
        if k >= 3 and (self.until is None or k < self.until):
            boxes.append([100, 10, 140, 50])
        return k, np.array(boxes, float)

    def __call__(self, img):
        k, boxes = self.faces(img)
        self.full.append(k)
        return dets(boxes)

    def detect_region(self, img, region, size):
        k, boxes = self.faces(img)
        self.regions.append((k, tuple(region)))
        if k in self.lose:
            return D.Detections.empty()
        inside = (boxes[:, 0] >= region[0]) & (boxes[:, 1] >= region[1]) & \
                 (boxes[:, 2] <= region[2]) & (boxes[:, 3] <= region[3])
        return dets(boxes[inside], np.full(int(inside.sum()), 0.65 if k in self.low else 0.9))


def fake_estimator(img, boxes):
    from asgpose import geometry

    n = len(boxes)
    R = np.repeat(np.eye(3)[None], n, 0)
    return SimpleNamespace(R=R, euler_deg=geometry.matrix_to_euler_deg(R),
                           confidence=np.ones(n))


def frames(n: int):
    for k in range(n):
        yield Frame(k, k / 10, np.full((60, 160, 3), k, np.uint8))


def run(det, n=10, ahead=True, **roi):
    """The fake's frames through ROI detection; two faces are not a crowd unless asked.
    ``ahead``: detection and tracking one frame ahead in a thread (as ``asgapp video``)."""
    results = []
    pipe = Pipeline(det, fake_estimator, IoUTracker(), None, [], detect_ahead=ahead,
                    roi=RoiSettings(**{"size": 32, "full_every": 4, "max_tracks": 2} | roi))
    stats = pipe.run(frames(n), on_frame=results.append)
    return results, stats


@pytest.mark.parametrize("roi", [{}, {"max_tracks": 1}, {"max_tracks": 1, "crowd_hold": 2}])
def test_detection_ahead_in_a_thread_changes_nothing(roi):
    # The regions come from the tracks of the frame before: the thread runs the tracker too,
    # so it has them, in the same order as the loop.
    got = {}
    for ahead in (False, True):
        det = FakeDetector(lose={6}, until=6)
        results, stats = run(det, n=12, ahead=ahead, **roi)
        got[ahead] = (det.full, det.regions, stats.roi_frames, stats.full_frames,
                      [(r.face_ids.tolist(), r.boxes.tolist()) for r in results])
    assert got[True] == got[False]


def test_full_frame_every_n_frames_regions_between():
    det = FakeDetector()
    results, stats = run(det)
    assert det.full == [0, 4, 8]
    assert sorted({k for k, _ in det.regions}) == [1, 2, 3, 5, 6, 7, 9]
    assert (stats.full_frames, stats.roi_frames, stats.detected_frames) == (3, 7, 10)
    assert "ROI detection on 7 of 10 detection frames" in stats.summary()
    # The face found again in each region keeps its id and follows its box.
    assert all(r.face_ids.tolist()[:1] == [1] for r in results)
    assert [r.boxes[0, 0] for r in results] == [10 + k for k in range(10)]
    # The second face (from frame 3) waits for the next full detection, frame 4.
    assert [len(r) for r in results] == [1, 1, 1, 1, 2, 2, 2, 2, 2, 2]


def test_a_lost_face_or_a_low_score_is_a_full_detection_on_that_frame():
    det = FakeDetector(lose={2}, low={4})
    results, stats = run(det)
    # Frame 2 loses its face, frame 4 finds it with 0.65 < min_score; 8 is due (4 + 4).
    assert det.full == [0, 2, 4, 8]
    assert stats.full_frames == 4 and stats.roi_frames == 6
    # Nothing missed: those frames have the full detector's faces and scores.
    assert [len(r) for r in results][:5] == [1, 1, 1, 1, 2]
    assert results[2].boxes[0, 0] == 12 and results[4].det_scores.tolist() == [0.9, 0.9]


def test_more_faces_than_max_tracks_hold_the_full_frame():
    # Frame 4's full detection finds the second face: with one track allowed, every frame
    # after it is a full one while the hold lasts (here: for good).
    det = FakeDetector()
    results, stats = run(det, max_tracks=1)
    assert det.full == [0, 4, 5, 6, 7, 8, 9]
    assert sorted({k for k, _ in det.regions}) == [1, 2, 3]
    assert [len(r) for r in results] == [1, 1, 1, 1, 2, 2, 2, 2, 2, 2]


def test_the_crowd_hold_ends_crowd_frames_after_the_last_crowd():
    # The second face is there on frames 3-5. Frames 4 and 5 are full (a crowd found; two
    # tracks); 6 is full (two tracks, one lost there); 7 is two frames after the last crowd
    # (5): regions again until 10 is due.
    det = FakeDetector(until=6)
    _, stats = run(det, n=11, max_tracks=1, crowd_hold=2)
    assert det.full == [0, 4, 5, 6, 10]
    assert sorted({k for k, _ in det.regions}) == [1, 2, 3, 7, 8, 9]
    assert (stats.full_frames, stats.roi_frames) == (5, 6)
    # The default hold (300 frames) keeps the full frame.
    det = FakeDetector(until=6)
    run(det, n=11, max_tracks=1)
    assert det.full == [0, 4, 5, 6, 7, 8, 9, 10]


def test_regions_that_cost_the_full_frame_are_not_used():
    # A 160-px region is more input than the 160x64 frame itself.
    det = FakeDetector()
    _, stats = run(det, size=160)
    assert det.regions == [] and stats.full_frames == 10


def test_without_roi_the_detector_runs_on_every_frame():
    det = FakeDetector()
    stats = Pipeline(det, fake_estimator, IoUTracker(), None, []).run(frames(5))
    assert det.full == [0, 1, 2, 3, 4] and det.regions == []
    assert (stats.roi_frames, stats.full_frames) == (0, 0)
    assert "ROI" not in stats.summary()


def test_two_regions_on_one_face_give_one_detection():
    class OneFace:
        det_size = 640

        def __call__(self, img):
            raise AssertionError("no full frame expected")

        def detect_region(self, img, region, size):
            return dets([[100, 100, 140, 140], [300, 300, 340, 340]], [0.9, 0.8])

    roi = RoiDetection(OneFace(), RoiSettings(size=32, max_tracks=2))
    roi.last_full = 0
    img = np.zeros((480, 640, 3), np.uint8)
    got, full = roi.detect(img, 1, np.array([[100, 100, 140, 140], [102, 101, 141, 141.0]]))
    assert not full and len(got) == 1 and got.boxes[0].tolist() == [100, 100, 140, 140]


def test_region_box_is_on_the_grid():
    rng = np.random.default_rng(0)
    for _ in range(200):
        x0, y0 = rng.uniform(-50, 600, 2)
        w, h = rng.uniform(5, 300, 2)
        size = int(rng.choice([32, 96, 160, 256]))
        scale = float(rng.uniform(1, 3))
        r = region_box(np.array([x0, y0, x0 + w, y0 + h]), scale, size)
        side = r[2] - r[0]
        assert side == r[3] - r[1] and r[0] == np.floor(r[0]) and r[1] == np.floor(r[1])
        k = side / (size / 32)
        assert k == round(k) and side >= scale * max(w, h) - 1e-9
        assert side < scale * max(w, h) + size / 32 + 1e-9
        # Centred on the box to within the half pixel of the rounding.
        assert abs(r[0] + side / 2 - (x0 + w / 2)) <= 0.5 + 1e-9
    # floor(x + 0.5): a half pixel goes up, as in C++ (Python's round would go to even).
    assert region_box(np.array([0.5, 0.5, 32.5, 32.5]), 1.0, 32)[:2].tolist() == [1.0, 1.0]


@pytest.mark.parametrize("bad", [dict(size=100), dict(size=16), dict(scale=0.5),
                                 dict(full_every=0), dict(min_score=1.5),
                                 dict(max_tracks=0), dict(crowd_hold=-1)])
def test_bad_settings_are_usage_errors(bad):
    with pytest.raises(AppError) as e:
        RoiSettings(**bad).check()
    assert e.value.code == ExitCode.USAGE and "\n" not in e.value.message


# ------------------------------------------------------------------ the real detector


@pytest.fixture(scope="module")
def face_patch() -> np.ndarray:
    """320x320 of the committed synthetic clip's first frame, with a face in it."""
    cap = cv2.VideoCapture(str(committed_path("samples", "synth_clip.mp4")))
    ok, frame = cap.read()
    cap.release()
    assert ok
    return np.ascontiguousarray(frame[100:420, 20:340])


def test_region_detection_maps_back_to_frame_pixels(face_patch):
    yunet = D.YuNet(det_size=320, threads=1)
    full = yunet.detect(face_patch)
    assert len(full) >= 1
    # The whole patch as the region: the same 320x320 input, the same detections exactly.
    same = yunet.detect_region(face_patch, np.array([0, 0, 320, 320.0]), 320)
    assert np.array_equal(same.boxes, full.boxes) and np.array_equal(same.scores, full.scores)
    # The patch inside a bigger, black frame: the region finds it at its offset.
    big = np.zeros((400, 420, 3), np.uint8)
    big[40:360, 70:390] = face_patch
    moved = yunet.detect_region(big, np.array([70, 40, 390, 360.0]), 320)
    np.testing.assert_allclose(moved.boxes, full.boxes + [70, 40, 70, 40], atol=1e-9)
    np.testing.assert_allclose(moved.landmarks, full.landmarks + [70, 40], atol=1e-9)
    # Downscaled to 160: the same face, about the same box.
    small = yunet.detect_region(big, np.array([70, 40, 390, 360.0]), 160)
    assert D.iou_matrix(small.boxes[:1], moved.boxes[:1])[0, 0] > 0.8


# ------------------------------------------------------------------ options and the script


def test_cli_roi_and_session_options(tmp_path):
    model = make_standin_model(tmp_path / "m.onnx")
    clip = write_video(tmp_path / "c.avi", [np.full((120, 160, 3), 90, np.uint8)] * 4)
    r = run_cli("video", str(clip), "--out", str(tmp_path / "p.csv"), "--model", str(model),
                "--threads", "1", "--roi-detection", "--roi-size", "64", "--ort-opt-level",
                "basic", "--spinning", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "ROI detection on" in r.stderr
    for args in (["--roi-size", "100"], ["--roi-size", "16"], ["--ort-opt-level", "fast"],
                 ["--roi-scale", "0.5"], ["--roi-full-every", "0"],
                 ["--roi-max-tracks", "0"], ["--roi-crowd-hold", "-1"]):
        r = run_cli("video", str(clip), "--model", str(model), *args)
        assert r.returncode == ExitCode.USAGE, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_api_roi_argument(tmp_path):
    import asgapp

    model = make_standin_model(tmp_path / "m.onnx")
    hp = asgapp.HeadPose(model, threads=1, opt_level="extended", spinning=False)
    tr = hp.tracker(roi=RoiSettings(size=64))
    img = np.full((120, 160, 3), 90, np.uint8)
    assert len(tr.track(img)) == 0
    with pytest.raises(AppError) as e:
        hp.tracker(roi=RoiSettings(size=100))
    assert e.value.code == ExitCode.USAGE
    with pytest.raises(AppError):
        hp.tracker(roi="yes")
    with pytest.raises(AppError) as e:
        asgapp.HeadPose(model, opt_level="fast")
    assert e.value.code == ExitCode.USAGE


def _check_script():
    return load_script(REPO / "scripts" / "check_roi_detection.py")


def test_check_roi_detection_on_a_tiny_input(tmp_path, capsys):
    """The measurement script on 12 frames of the committed clip: both modes, the report,
    and the exit status on each side of the tolerance."""
    script = _check_script()
    model = make_standin_model(tmp_path / "m.onnx")
    clip = committed_path("samples", "synth_clip.mp4")
    common = [str(clip), "--model", str(model), "--frames", "12", "--threads", "1",
              "--roi-full-every", "5"]
    # The clip shows two faces: a crowd to the default settings, so every frame is full.
    assert script.main(common) == 0
    assert "24 faces; missing 0 faces on 0 frames" in (out := capsys.readouterr().out)
    assert "ROI on 0 of 12 detection frames" in out
    common += ["--roi-max-tracks", "2"]
    assert script.main(common) == 0
    out = capsys.readouterr().out
    assert "synth_clip.mp4: 12 frames, 24 faces; missing 0 faces on 0 frames" in out
    assert "ROI on 9 of 12 detection frames" in out and "FPS full" in out
    # An IoU no two detections reach: every ROI frame "misses" its faces.
    assert script.main([*common, "--iou", "0.9999", "--list", "2"]) == 1
    out = capsys.readouterr().out
    assert "missing 18 faces on 9 frames (75.00 %): 1, 2 (+7 more)" in out
    assert "over the tolerance: synth_clip.mp4" in out
    assert script.main([str(tmp_path / "none.mp4"), "--model", str(model)]) == \
        ExitCode.INPUT_UNREADABLE
    assert script.main([str(clip), "--model", str(model), "--roi-size", "100"]) == \
        ExitCode.USAGE
