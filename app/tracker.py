"""Multi-face tracker: greedy IoU matching with hit/miss rules, stable ``face_id``.

Specified exactly in ``docs/PIPELINE.md`` (the C++ client mirrors it); per detection frame:

1. IoU of every (live track, detection) pair, with the track's predicted box
   ``box + vel * (misses + 1)`` (constant velocity per detection frame).
2. Pairs with IoU >= ``iou_min`` sorted by IoU descending, ties by track id ascending, then
   detection index ascending; taken greedily when neither side is taken yet.
3. Matched track: ``vel = VEL_KEEP * vel + (1 - VEL_KEEP) * (det - box) / (misses + 1)``;
   box, score <- detection; ``hits += 1``; ``misses = 0``.
4. Unmatched detection (in detection order): new track, ``vel = 0``, id = next id
   (1, 2, ...; never reused).
5. Unmatched track: ``misses += 1``; removed when ``misses > max_misses`` or when it is still
   tentative (``hits < min_hits``) and missed once.

Every detection is reported with its track's id, whether tentative or not. On frames where
detection is skipped (``--every N``), :meth:`hold` reports the tracks matched on the last
detection frame with their last boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .detector import iou_matrix

IOU_MIN = 0.3
#: Detection frames a confirmed track survives unseen (occlusion gaps).
MAX_MISSES = 15
#: A track with fewer hits is tentative: one miss removes it (a false positive dies fast).
MIN_HITS = 3
#: Weight of the previous velocity in its exponential average.
VEL_KEEP = 0.5


@dataclass
class Track:
    id: int
    box: np.ndarray
    score: float
    hits: int = 1
    misses: int = 0
    vel: np.ndarray | None = None
    #: ``(5, 2)`` landmarks of the last matched detection (reported on held frames).
    landmarks: np.ndarray | None = None

    def predicted(self) -> np.ndarray:
        return self.box if self.vel is None else self.box + self.vel * (self.misses + 1)


@dataclass
class Tracked:
    """Faces of one frame: ``ids`` ``(K,)``, ``boxes`` ``(K, 4)``, ``scores`` ``(K,)``;
    ``index`` ``(K,)`` the detection each came from (-1 when held); ``landmarks``
    ``(K, 5, 2)``, the detection's (NaN when the detector gave none)."""

    ids: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    index: np.ndarray
    #: Ids removed by this update (their smoother state can go).
    removed: list[int]
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 2)))


def greedy_match(iou: np.ndarray, track_ids: np.ndarray,
                 iou_min: float) -> list[tuple[int, int]]:
    """``(T, D)`` IoU -> ``(track_row, det_col)`` pairs by the rule above."""
    rows, cols = np.nonzero(iou >= iou_min)
    order = sorted(zip(rows.tolist(), cols.tolist(), strict=True),
                   key=lambda rc: (-iou[rc[0], rc[1]], int(track_ids[rc[0]]), rc[1]))
    used_t, used_d, out = set(), set(), []
    for r, c in order:
        if r in used_t or c in used_d:
            continue
        used_t.add(r)
        used_d.add(c)
        out.append((r, c))
    return out


class IoUTracker:
    def __init__(self, iou_min: float = IOU_MIN, max_misses: int = MAX_MISSES,
                 min_hits: int = MIN_HITS) -> None:
        self.iou_min = iou_min
        self.max_misses = max_misses
        self.min_hits = min_hits
        self.tracks: list[Track] = []
        self.next_id = 1

    def update(self, boxes: np.ndarray, scores: np.ndarray,
               landmarks: np.ndarray | None = None) -> Tracked:
        """One detection frame, detections best first; ``landmarks`` ``(K, 5, 2)`` or None."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        lms = (np.full((len(boxes), 5, 2), np.nan) if landmarks is None
               else np.asarray(landmarks, np.float64).reshape(-1, 5, 2))
        ids = np.array([t.id for t in self.tracks], np.int64)
        tb = np.array([t.predicted() for t in self.tracks]).reshape(-1, 4)
        pairs = greedy_match(iou_matrix(tb, boxes), ids, self.iou_min)
        det_to_track = {c: r for r, c in pairs}
        det_ids = np.zeros(len(boxes), np.int64)
        matched_rows = set()
        for c in range(len(boxes)):
            if c in det_to_track:
                t = self.tracks[det_to_track[c]]
                step = (boxes[c] - t.box) / (t.misses + 1)
                t.vel = step * (1 - VEL_KEEP) if t.vel is None else \
                    VEL_KEEP * t.vel + (1 - VEL_KEEP) * step
                t.box, t.score = boxes[c].copy(), float(scores[c])
                t.landmarks = lms[c].copy()
                t.hits += 1
                t.misses = 0
                matched_rows.add(det_to_track[c])
                det_ids[c] = t.id
        removed: list[int] = []
        kept: list[Track] = []
        for r, t in enumerate(self.tracks):
            if r not in matched_rows:
                t.misses += 1
                if t.misses > self.max_misses or t.hits < self.min_hits:
                    removed.append(t.id)
                    continue
            kept.append(t)
        for c in range(len(boxes)):
            if c not in det_to_track:
                t = Track(self.next_id, boxes[c].copy(), float(scores[c]),
                          landmarks=lms[c].copy())
                self.next_id += 1
                kept.append(t)
                det_ids[c] = t.id
        self.tracks = kept
        order = np.argsort(det_ids, kind="stable")
        return Tracked(det_ids[order], boxes[order], scores[order], order.astype(np.int64),
                       removed, lms[order])

    def predicted_live(self) -> np.ndarray:
        """``(T, 4)`` predicted boxes (:meth:`Track.predicted`) of the tracks seen on the last
        detection frame (``misses == 0``), in track order: where ROI detection
        (:mod:`asgapp.roi`) looks for them on the next detection frame."""
        return np.array([t.predicted() for t in self.tracks if t.misses == 0],
                        np.float64).reshape(-1, 4)

    def hold(self) -> Tracked:
        """Tracks seen on the last detection frame, unchanged (for frames not detected)."""
        live = sorted((t for t in self.tracks if t.misses == 0), key=lambda t: t.id)
        return Tracked(np.array([t.id for t in live], np.int64),
                       np.array([t.box for t in live]).reshape(-1, 4),
                       np.array([t.score for t in live], np.float64),
                       np.full(len(live), -1, np.int64), [],
                       np.array([t.landmarks if t.landmarks is not None
                                 else np.full((5, 2), np.nan) for t in live]).reshape(-1, 5, 2))
