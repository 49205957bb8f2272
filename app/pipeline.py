"""Compose source -> detector -> crop/pose -> tracker -> smoother -> sinks.

The parts never import each other; this module passes plain arrays between them
(supervision style) and times every stage. It only writes to the sinks: whether they commit
or discard is their owner's (``asgapp.runner.run``, through the sinks' context managers).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import closing
from dataclasses import dataclass, field

import numpy as np

from .camera import DEFAULT_FOV_DEG, focal_from_fov, head_position
from .prefetch import iter_ahead
from .results import FrameResult
from .roi import RoiDetection, RoiSettings

STAGES = ("decode", "detect", "pose", "track", "smooth", "write")


@dataclass
class Stats:
    frames: int = 0
    faces: int = 0
    detected_frames: int = 0
    #: Detection frames served by regions around the tracked faces (ROI detection), and
    #: by the full frame: both stay 0 without ROI detection.
    roi_frames: int = 0
    full_frames: int = 0
    wall_s: float = 0.0
    stage_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def stage_ms(self) -> dict[str, float]:
        n = max(self.frames, 1)
        return {k: 1000.0 * v / n for k, v in self.stage_s.items()}

    def summary(self) -> str:
        ms = " ".join(f"{k} {v:.1f}" for k, v in self.stage_ms().items())
        roi = (f"; ROI detection on {self.roi_frames} of "
               f"{self.roi_frames + self.full_frames} detection frames"
               if self.roi_frames + self.full_frames else "")
        return (f"{self.frames} frames, {self.faces} faces, {self.fps:.1f} FPS in "
                f"{self.wall_s:.1f} s; ms/frame: {ms}{roi}")


class Pipeline:
    """Run a source through the parts into the sinks.

    ``detector(image) -> obj`` with ``.boxes`` ``(K, 4)``, ``.scores`` ``(K,)`` best first
    and optionally ``.landmarks`` ``(K, 5, 2)``;
    ``estimator(image, boxes) -> obj`` with ``.R``, ``.euler_deg``, ``.confidence``;
    ``tracker.update(boxes, scores, landmarks)`` / ``tracker.hold()`` -> ids, boxes, scores,
    removed, landmarks; ``smoother(ids, R, t)`` and ``smoother.forget(ids)``; sinks
    ``write(result)``. ``focal_px``: the camera's focal length in pixels for the head
    position (None: from ``fov_deg`` and each frame's width, :mod:`asgapp.camera`).
    ``roi``: :class:`asgapp.roi.RoiSettings` for detection on a budget (the detector then
    needs ``detect_region`` and the tracker ``predicted_live``); None: the full frame on
    every detection frame.
    """

    def __init__(self, detector, estimator, tracker, smoother=None, sinks: Iterable = (),
                 max_faces: int = 0, detect_every: int = 1, detect_ahead: bool = False,
                 focal_px: float | None = None, fov_deg: float = DEFAULT_FOV_DEG,
                 roi: RoiSettings | None = None) -> None:
        self.detector = detector
        self.estimator = estimator
        self.tracker = tracker
        self.smoother = smoother
        self.sinks = list(sinks)
        self.max_faces = int(max_faces)
        self.detect_every = max(1, int(detect_every))
        #: Run detection and tracking one frame ahead in a thread, overlapping them with the
        #: pose of the frame before. Results are identical: detection (full frame or the
        #: regions around the tracks) and tracking depend on the frames only, never on a
        #: pose, so they run in the same order either way.
        self.detect_ahead = detect_ahead
        self.roi = RoiDetection(detector, roi) if roi is not None else None
        self.keep_images = any(getattr(s, "needs_image", False) for s in self.sinks)
        self.focal_px = focal_px
        self.fov_deg = fov_deg

    def _wants_detection(self, n: int) -> bool:
        return n % self.detect_every == 0

    def process(self, frame, stats: Stats) -> FrameResult:
        """One frame through detection, tracking, pose and smoothing (``stats.frames``: the
        number of frames before it)."""
        return self._finish(frame, self._detect_track(frame.image, stats.frames, stats), stats)

    def _detect_track(self, img: np.ndarray, n: int, stats: Stats):
        """Detection (on detection frames) and tracking of processed frame ``n`` -> the
        tracker's output. Touches only the detector, the tracker and their counters, so it
        can run in a thread one frame ahead of :meth:`_finish`."""
        t0 = time.perf_counter()
        if self._wants_detection(n):
            det = self._detect(img, n, stats)
            boxes, scores = det.boxes, det.scores
            landmarks = getattr(det, "landmarks", None)
            if self.max_faces > 0:
                boxes, scores = boxes[: self.max_faces], scores[: self.max_faces]
                if landmarks is not None:
                    landmarks = landmarks[: self.max_faces]
            t1 = time.perf_counter()
            tr = self.tracker.update(boxes, scores, landmarks)
            stats.detected_frames += 1
        else:
            t1 = time.perf_counter()
            tr = self.tracker.hold()
        st = stats.stage_s
        st["detect"] += t1 - t0
        st["track"] += time.perf_counter() - t1
        return tr

    def _finish(self, frame, tr, stats: Stats) -> FrameResult:
        """Pose, smoothing and position of a frame whose tracks are ``tr``."""
        img = frame.image
        t2 = time.perf_counter()
        poses = self.estimator(img, tr.boxes)
        t3 = time.perf_counter()
        R = poses.R
        euler = poses.euler_deg
        if self.smoother is not None:
            self.smoother.forget(tr.removed)
            if len(tr.ids):
                R = self.smoother(tr.ids, R, frame.time_s)
                euler = _euler_deg(R)
        h, w = img.shape[:2]
        focal = self.focal_px if self.focal_px is not None else focal_from_fov(w, self.fov_deg)
        position = head_position(tr.boxes, w, h, focal)
        t4 = time.perf_counter()
        st = stats.stage_s
        st["pose"] += t3 - t2
        st["smooth"] += t4 - t3
        return FrameResult(frame.index, frame.time_s, tr.ids, tr.boxes, tr.scores, R, euler,
                           poses.confidence, img if self.keep_images else None,
                           getattr(frame, "origin", ""), tr.landmarks, position)

    def _detect(self, img: np.ndarray, n: int, stats: Stats):
        if self.roi is None:
            return self.detector(img)
        det, full = self.roi.detect(img, n, self.tracker.predicted_live())
        if full:
            stats.full_frames += 1
        else:
            stats.roi_frames += 1
        return det

    def frames(self, source: Iterable, stats: Stats) -> Iterator[FrameResult]:
        """Each frame of ``source`` through the parts, in order, counted in ``stats`` (what the
        consumer does with a result is not timed here). The Python API iterates this; closing
        the iterator closes the source's."""
        it = self._tracked(source, stats) if self.detect_ahead else \
            ((f, None) for f in source)
        try:
            while True:
                t0 = time.perf_counter()
                try:
                    frame, tr = next(it)
                except StopIteration:
                    return
                stats.stage_s["decode"] += time.perf_counter() - t0
                res = self.process(frame, stats) if tr is None else \
                    self._finish(frame, tr, stats)
                # Counted before the consumer sees the result: process() reads stats.frames
                # as the number of frames before this one (detection every N).
                stats.frames += 1
                stats.faces += len(res)
                yield res
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    def run(self, source: Iterable, on_frame: Callable[[FrameResult], None] | None = None
            ) -> Stats:
        stats = Stats()
        start = time.perf_counter()
        with closing(self.frames(source, stats)) as results:
            for res in results:
                t1 = time.perf_counter()
                for s in self.sinks:
                    s.write(res)
                stats.stage_s["write"] += time.perf_counter() - t1
                if on_frame is not None:
                    on_frame(res)
        stats.wall_s = time.perf_counter() - start
        return stats

    def _tracked(self, source: Iterable, stats: Stats) -> Iterator:
        """``(frame, tracker output)`` with detection and tracking in a thread ahead.

        The queue is bounded (2 frames): memory stays flat. ``decode`` then measures the
        main thread's wait, ``detect`` and ``track`` the thread's own time.
        """

        def work() -> Iterator:
            for n, frame in enumerate(source):
                yield frame, self._detect_track(frame.image, n, stats)

        return iter_ahead(work(), depth=2, join_s=5.0)


def _euler_deg(R: np.ndarray) -> np.ndarray:
    from asgpose.geometry import matrix_to_euler_deg

    return matrix_to_euler_deg(R)
