"""The per-frame result every sink consumes (plain data; no part knows another)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FrameResult:
    """Faces of one frame, ordered by ``face_ids`` ascending.

    ``boxes`` ``(K, 4)`` detector boxes x0, y0, x1, y1; ``det_scores`` ``(K,)``;
    ``R`` ``(K, 3, 3)`` pose matrices; ``euler_deg`` ``(K, 3)`` (pitch, yaw, roll);
    ``confidence`` ``(K,)``. ``image`` is the frame (BGR) for sinks that draw.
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

    def __len__(self) -> int:
        return len(self.face_ids)
