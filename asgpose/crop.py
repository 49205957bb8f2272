"""Face crops: the one crop function used by training data, the renderer and the runtime.

Boxes are ``(4,)`` float arrays ``(x0, y0, x1, y1)`` in pixels of the full image.

Framing contract (``docs/CONVENTIONS.md``): the model sees the *landmark protocol* crop
of FSA-Net: the box of the visible 2D landmarks grown by ``LANDMARK_MARGIN`` of its size
on every side. The runtime turns a detector box into the same framing with
:func:`crop_box_from_detection`. Plain numpy + OpenCV: no torch here.
"""

from __future__ import annotations

import cv2
import numpy as np

#: FSA-Net's AFLW2000 protocol: 0.6 of the landmark box size added on each side.
LANDMARK_MARGIN = 0.6


def landmark_box(points: np.ndarray) -> np.ndarray:
    """Tight box of the *visible* points. ``(N, 2)`` -> ``(4,)``.

    Points with a negative x (AFLW stores missing landmarks as x = -1) or NaN are ignored.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(p).all(axis=1) & (p[:, 0] >= 0)
    if not ok.any():
        raise ValueError("no visible landmark to build a box from")
    p = p[ok]
    return np.array([p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()])


def box_or_image(box: np.ndarray | None, image: np.ndarray) -> np.ndarray:
    """``box`` as float64 ``(4,)``, or the whole ``image`` ``(0, 0, W, H)`` when None (a record
    without a protocol box: the image is already the crop)."""
    if box is None:
        return np.array([0.0, 0.0, float(image.shape[1]), float(image.shape[0])])
    return np.asarray(box, dtype=np.float64)


def expand_box(box: np.ndarray, margin: float,
               image_wh: tuple[int, int] | None = None) -> np.ndarray:
    """Grow a box by ``margin`` of its width/height on each side, optionally clipped."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    w, h = x1 - x0, y1 - y0
    out = np.array([x0 - margin * w, y0 - margin * h, x1 + margin * w, y1 + margin * h])
    if image_wh is not None:
        out = clip_box(out, image_wh)
    return out


def clip_box(box: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """Clip a box to ``[0, W] x [0, H]``."""
    W, H = image_wh
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    return np.array([max(x0, 0.0), max(y0, 0.0), min(x1, float(W)), min(y1, float(H))])


def square_box(box: np.ndarray, scale: float = 1.0,
               shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Square box centred on ``box`` (plus ``shift`` x side), side = ``scale`` x max(w, h)."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    side = scale * max(x1 - x0, y1 - y0)
    cx = 0.5 * (x0 + x1) + shift[0] * side
    cy = 0.5 * (y0 + y1) + shift[1] * side
    return np.array([cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2])


def landmark_crop_box(points: np.ndarray, image_wh: tuple[int, int] | None = None,
                      margin: float = LANDMARK_MARGIN) -> np.ndarray:
    """The protocol crop box from landmarks (FSA-Net: visible points, margin 0.6, clipped)."""
    return expand_box(landmark_box(points), margin, image_wh)


# Detector (YuNet 2023mar) box -> protocol framing, fitted on the 16 AFLW2000 fixtures by
# experiments/calibrate_crop.py (medians: scale 1.606, shift (0.006, 0.079)); x shift set to 0
# by left/right symmetry. Mean IoU with the landmark protocol box 0.84 (0.78 unshifted).
DETECTION_SCALE = 1.61
DETECTION_SHIFT = (0.0, 0.08)


def crop_box_from_detection(box: np.ndarray, scale: float = DETECTION_SCALE,
                            shift: tuple[float, float] = DETECTION_SHIFT) -> np.ndarray:
    """Runtime crop box from a face detector box, framed like :func:`landmark_crop_box`."""
    return square_box(box, scale, shift)


def crop_affine(box: np.ndarray, size: int) -> np.ndarray:
    """``(2, 3)`` affine that maps the box onto a ``size`` x ``size`` image (aspect not kept)."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    sx = size / max(x1 - x0, 1e-6)
    sy = size / max(y1 - y0, 1e-6)
    return np.array([[sx, 0.0, -x0 * sx], [0.0, sy, -y0 * sy]])


def crop(image: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """Cut ``box`` out of ``image`` (H, W, C) and resize to ``(size, size, C)``.

    Parts of the box outside the image are filled with black, as a padded frame would be.
    A non-square box is stretched, as in the papers' protocol.
    """
    A = crop_affine(box, size)
    return cv2.warpAffine(image, A, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
