"""The head's 3-D position from its detector box: a pinhole camera and an assumed face size.

A single camera cannot measure distance; this estimate assumes every face is an adult's. The
YuNet box of a face spans about ``FACE_HEIGHT_M`` from brows to chin at the depth of the head
centre, so a box ``h`` pixels tall is at depth ``Z = f * FACE_HEIGHT_M / h``, with ``f`` the
focal length in pixels. The box height, not its width, because it changes least as the head
turns (yaw), the commonest motion. The box centre's ray gives ``X`` and ``Y``, with the
principal point at the image centre. ``docs/PIPELINE.md`` §4 states the same for the C++ client.

Calibration (``FACE_HEIGHT_M``): the committed sample clip, whose camera and head centres are
known (``asgpose.synth.video.plan_video``; 160 faces, median 0.185 m, std 4 %), and the one
real BIWI frame with a measured head centre (0.199 m).
"""

from __future__ import annotations

import math

import numpy as np

#: Box height of an adult face at the depth of the head centre, metres.
FACE_HEIGHT_M = 0.19
#: Horizontal field of view assumed when no focal length is given: a typical webcam
#: (Kinect v1, which BIWI used: 63 deg; the sample clip: 55 deg).
DEFAULT_FOV_DEG = 60.0


def focal_from_fov(width: int, fov_deg: float = DEFAULT_FOV_DEG) -> float:
    """Focal length in pixels of a ``width``-pixel image with horizontal field of view
    ``fov_deg``."""
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


def head_position(boxes: np.ndarray, width: int, height: int, focal_px: float) -> np.ndarray:
    """``(K, 4)`` detector boxes x0, y0, x1, y1 -> ``(K, 3)`` head positions in metres, in
    the OpenCV camera frame (x right, y down, z forward from the camera)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    # The same operations, in the same order, as the C++ client (identical doubles).
    z = focal_px * FACE_HEIGHT_M / (b[:, 3] - b[:, 1])
    x = ((b[:, 0] + b[:, 2]) / 2.0 - width / 2.0) * z / focal_px
    y = ((b[:, 1] + b[:, 3]) / 2.0 - height / 2.0) * z / focal_px
    return np.stack([x, y, z], axis=1)
