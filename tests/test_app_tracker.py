"""Tracker on synthetic box sequences: stable ids, crossing, occlusion gaps, tentative tracks."""

from __future__ import annotations

import numpy as np
from asgapp.tracker import MAX_MISSES, IoUTracker, greedy_match


def box(cx: float, cy: float, s: float = 40.0) -> np.ndarray:
    return np.array([cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2])


def ids_by_x(tr) -> list[int]:
    """Ids ordered by the x of their box centre."""
    cx = (tr.boxes[:, 0] + tr.boxes[:, 2]) / 2
    return tr.ids[np.argsort(cx)].tolist()


def test_two_faces_keep_their_ids_and_rows_are_sorted_by_id():
    t = IoUTracker()
    for k in range(10):
        # Detector order changes every frame: ids must not.
        b = [box(100 + 2 * k, 100), box(300 - 2 * k, 100)]
        s = [0.9, 0.8]
        if k % 2:
            b, s = b[::-1], s[::-1]
        tr = t.update(np.array(b), np.array(s))
        assert ids_by_x(tr) == [1, 2]
        assert tr.ids.tolist() == [1, 2]


def test_crossing_faces_swap_sides_but_keep_ids():
    t = IoUTracker()
    seen = []
    for k in range(21):
        # A moves right, B moves left, 10 px per frame; they cross at k = 10, B in front.
        a, b = box(100 + 10 * k, 100), box(300 - 10 * k, 104)
        dets = [b] if k == 10 else [a, b]
        tr = t.update(np.array(dets), np.ones(len(dets)))
        seen.append(dict(zip(tr.ids.tolist(), tr.boxes[:, 0].tolist(), strict=True)))
    # Before the crossing id 1 is on the left; after it, id 1 is on the right.
    assert seen[0][1] < seen[0][2]
    assert seen[20][1] > seen[20][2]
    assert t.next_id == 3


def test_occlusion_gap_keeps_the_id_up_to_max_misses():
    t = IoUTracker()
    for _ in range(5):
        t.update(box(100, 100)[None], [0.9])
    for _ in range(MAX_MISSES):
        tr = t.update(np.zeros((0, 4)), [])
        assert tr.removed == []
    assert t.update(box(102, 100)[None], [0.9]).ids.tolist() == [1]
    # One gap longer than MAX_MISSES: the track is gone, a new id starts.
    for _ in range(MAX_MISSES + 1):
        tr = t.update(np.zeros((0, 4)), [])
    assert tr.removed == [1]
    assert t.update(box(102, 100)[None], [0.9]).ids.tolist() == [2]


def test_tentative_track_dies_after_one_miss():
    t = IoUTracker()
    t.update(np.array([box(100, 100), box(400, 100)]), [0.9, 0.7])
    t.update(box(100, 100)[None], [0.9])
    tr = t.update(np.array([box(100, 100), box(400, 100)]), [0.9, 0.7])
    # Track 2 (one hit, then missed) was removed; the reappearing face is id 3.
    assert tr.ids.tolist() == [1, 3]


def test_greedy_match_prefers_highest_iou_and_breaks_ties_by_id():
    iou = np.array([[0.5, 0.9], [0.6, 0.0]])
    assert sorted(greedy_match(iou, np.array([1, 2]), 0.3)) == [(0, 1), (1, 0)]
    tie = np.array([[0.5], [0.5]])
    assert greedy_match(tie, np.array([7, 3]), 0.3) == [(1, 0)]
    assert greedy_match(np.array([[0.2]]), np.array([1]), 0.3) == []


def test_hold_reports_last_boxes_of_tracks_seen_last_time():
    t = IoUTracker()
    t.update(np.array([box(100, 100), box(300, 100)]), [0.9, 0.8])
    h = t.hold()
    assert h.ids.tolist() == [1, 2]
    assert np.allclose(h.boxes[0], box(100, 100)) and np.allclose(h.scores, [0.9, 0.8])
