"""Detection on a budget: find each tracked face again in a small region around it, and run
the full-frame detector only every few frames, or when a face is lost (``docs/PIPELINE.md``
§2, "Detection on a budget"; the C++ client mirrors it in ``Pipeline::Impl::detect``).

The full-frame detector at 640 is most of a frame's time. A region of ``size`` x ``size``
pixels (160: 1/10 of a 640x384 input) around a face that was there a frame ago finds it
again for a fraction of that. New faces appear only in full-frame detections, so a face
that walks in is found up to ``full_every`` frames late: ``scripts/check_roi_detection.py``
counts those frames on real videos before this mode can become the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .detector import DET_SIZE, NMS_IOU, Detections, iou_matrix, letterbox_size, nms
from .errors import AppError, ExitCode
from .tracker import IOU_MIN

#: Defaults of :class:`RoiSettings` (the CLI's and the C++ client's ``RoiOptions``).
ROI_SIZE = 160
ROI_SCALE = 2.0
ROI_FULL_EVERY = 10
ROI_MIN_SCORE = 0.7
#: Regions serve scenes of at most this many faces. In a crowd, faces that the full detector
#: finds on some frames and not others (small, turned, near its score threshold) are not
#: tracked between full detections, so regions miss them for up to ``full_every`` frames
#: (``scripts/check_roi_detection.py``: 10 % and 34 % of the frames of the two crowd
#: videos), and with many faces the regions save little. One face, a driver's or a webcam's,
#: is where they pay.
ROI_MAX_TRACKS = 1
#: Frames after a full detection that found more than ``max_tracks`` faces during which every
#: detection frame is a full one (10 s at 30 FPS). Crowds thin out and fill again: on the
#: crowd clip a scene of one face turned into three within a frame, and low-score faces
#: flicker in for a frame or two, both of which the regions would miss.
ROI_CROWD_HOLD = 300


@dataclass(frozen=True)
class RoiSettings:
    """``size``: side of the detector input for one region (a multiple of 32);
    ``scale``: region side / the tracked box's long side (room for the face to move);
    ``full_every``: a full-frame detection at least every this many frames;
    ``min_score``: a face found again with a lower score triggers a full-frame detection
    on the same frame (the region may have cut it, or it is turning away);
    ``max_tracks``: regions only while at most this many faces are tracked
    (:data:`ROI_MAX_TRACKS`); ``crowd_hold``: and not within this many frames of a full
    detection that found more (:data:`ROI_CROWD_HOLD`)."""

    size: int = ROI_SIZE
    scale: float = ROI_SCALE
    full_every: int = ROI_FULL_EVERY
    min_score: float = ROI_MIN_SCORE
    max_tracks: int = ROI_MAX_TRACKS
    crowd_hold: int = ROI_CROWD_HOLD

    def check(self) -> RoiSettings:
        """Itself; a bad value is a usage error (exit code 2), one line."""
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise AppError(ExitCode.USAGE, what)

        need(32 <= self.size <= 2048 and self.size % 32 == 0,
             f"roi size must be a multiple of 32 in 32..2048, not {self.size}")
        need(1.0 <= self.scale <= 16.0, f"roi scale must be in 1..16, not {self.scale}")
        need(self.full_every >= 1, f"roi full-every must be >= 1, not {self.full_every}")
        need(0.0 <= self.min_score <= 1.0, f"roi min-score must be in 0..1, not "
                                           f"{self.min_score}")
        need(self.max_tracks >= 1, f"roi max-tracks must be >= 1, not {self.max_tracks}")
        need(self.crowd_hold >= 0, f"roi crowd-hold must be >= 0, not {self.crowd_hold}")
        return self


def region_box(predicted: np.ndarray, scale: float, size: int) -> np.ndarray:
    """The square region around a track's predicted box, on a grid: side ``scale`` x the
    box's long side rounded up to a multiple of ``size / 32``, corner on whole pixels, centred
    on the box (C++ ``roi_region``).

    Why a grid: the network pixel ``u`` then samples frame pixel ``u * k / 32 + x0``, exact
    in float32, so pip OpenCV's ``warpAffine`` and the C++ client's copy give the same
    pixels (an arbitrary region differs in a few of them), and the region does not move
    with every sub-pixel change of the box. YuNet is not shift-equivariant below its
    anchors' stride: regions that follow the boxes exactly feed each box's jitter back into
    the next region, and two runtimes that differ in the last digit drift apart.
    """
    x0, y0, x1, y1 = (float(v) for v in np.asarray(predicted, np.float64).reshape(4))
    step = size / 32
    side = step * max(1, math.ceil(scale * max(x1 - x0, y1 - y0) / step))
    # floor(x + 0.5), not Python's round-half-even: the C++ client must get the same corner.
    rx = math.floor(0.5 * (x0 + x1) - side / 2 + 0.5)
    ry = math.floor(0.5 * (y0 + y1) - side / 2 + 0.5)
    return np.array([rx, ry, rx + side, ry + side], np.float64)


class RoiDetection:
    """Chooses, per detection frame, between the regions and the full frame, and runs them.

    ``detector`` needs ``detect(frame)`` (``__call__``) and ``detect_region(frame, region,
    size)`` (:class:`asgapp.detector.YuNet`).
    """

    def __init__(self, detector, settings: RoiSettings) -> None:
        self.detector = detector
        self.settings = settings.check()
        #: The processed frame of the last full-frame detection (None: none yet).
        self.last_full: int | None = None
        #: The processed frame of the last full-frame detection that found more than
        #: ``max_tracks`` faces (None: none yet).
        self.last_crowd: int | None = None

    def detect(self, frame_bgr: np.ndarray, n: int, predicted: np.ndarray
               ) -> tuple[Detections, bool]:
        """``(detections, full)`` of processed frame ``n``, ``full`` telling whether the full
        frame was detected; ``predicted`` ``(T, 4)``: the predicted boxes of the tracks seen
        on the last detection frame (``IoUTracker.predicted_live``).

        A full-frame detection when one is due (the first frame, ``full_every`` frames since
        the last), when more than ``max_tracks`` faces are tracked or a full detection found
        more within ``crowd_hold`` frames, when the regions would cost as much as the full
        frame, or when a region
        loses its face (no detection with IoU >= ``tracker.IOU_MIN`` with the predicted
        box, or its best has a score below ``min_score``): that frame then has the full
        detector's faces, so a lost face costs one full detection, not a missed frame.
        Otherwise, per track in order, the region's detection with the highest IoU with the
        predicted box (ties: the better score); those go through NMS as the full frame's
        do, and come out best score first. No tracks and none due: no faces (new faces wait
        for the next full detection).
        """
        s = self.settings
        due = self.last_full is None or n - self.last_full >= s.full_every
        crowd = len(predicted) > s.max_tracks or (
            self.last_crowd is not None and n - self.last_crowd < s.crowd_hold)
        if not due and not crowd and self._cheaper(frame_bgr, len(predicted)):
            found = self._regions(frame_bgr, predicted)
            if found is not None:
                return found, False
        self.last_full = n
        det = self.detector(frame_bgr)
        if len(det) > s.max_tracks:
            self.last_crowd = n
        return det, True

    def _cheaper(self, frame_bgr: np.ndarray, regions: int) -> bool:
        # Input pixels: the detector's cost is about proportional to them.
        h, w = frame_bgr.shape[:2]
        _, pw, ph = letterbox_size(w, h, getattr(self.detector, "det_size", DET_SIZE))
        return regions * self.settings.size ** 2 < pw * ph

    def _regions(self, frame_bgr: np.ndarray, predicted: np.ndarray) -> Detections | None:
        s = self.settings
        picked: list[Detections] = []
        for p in np.asarray(predicted, np.float64).reshape(-1, 4):
            det = self.detector.detect_region(frame_bgr, region_box(p, s.scale, s.size),
                                              s.size)
            if len(det) == 0:
                return None
            iou = iou_matrix(p[None], det.boxes)[0]
            # argmax takes the first of equal IoUs: detections come best score first.
            k = int(np.argmax(iou))
            if iou[k] < IOU_MIN or det.scores[k] < s.min_score:
                return None
            picked.append(det.take(slice(k, k + 1)))
        if not picked:
            return Detections.empty()
        merged = Detections(np.concatenate([d.boxes for d in picked]),
                            np.concatenate([d.scores for d in picked]),
                            np.concatenate([d.landmarks for d in picked]))
        # Two tracks' regions can hold the same face: one detection, as the full frame has.
        return merged.take(nms(merged.boxes, merged.scores,
                               getattr(self.detector, "iou_threshold", NMS_IOU)))
