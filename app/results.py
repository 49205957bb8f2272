"""The per-frame result every sink consumes (plain data; no part knows another)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FrameResult:
    """Faces of one frame, ordered by ``face_ids`` ascending.

    ``boxes`` ``(K, 4)`` detector boxes x0, y0, x1, y1; ``det_scores`` ``(K,)``;
    ``R`` ``(K, 3, 3)`` pose matrices; ``euler_deg`` ``(K, 3)`` (pitch, yaw, roll: the order
    of ``asgpose.geometry``; the CSV and :class:`asgapp.Face` name them instead);
    ``confidence`` ``(K,)``; ``landmarks`` ``(K, 5, 2)`` the detector's five points (None:
    the detector gave none); ``position`` ``(K, 3)`` the head position estimate in metres
    (:mod:`asgapp.camera`; None: not computed); ``position_pnp`` ``(K, 3)`` the estimate from
    the landmarks and ``R`` (``camera.head_position_pnp``; None: not computed). ``image`` is
    the frame (BGR) for sinks that draw.
    """

    index: int
    time_s: float
    face_ids: np.ndarray
    boxes: np.ndarray
    det_scores: np.ndarray
    R: np.ndarray
    euler_deg: np.ndarray
    confidence: np.ndarray
    image: np.ndarray | None = None
    origin: str = ""
    landmarks: np.ndarray | None = None
    position: np.ndarray | None = None
    position_pnp: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.face_ids)
