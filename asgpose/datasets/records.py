"""The record every reader returns, image loading and the benchmark angle filter.

Plain numpy + OpenCV (no torch): the runtime's evaluation tools may import it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from asgpose import geometry

#: Benchmark protocol (FSA-Net, Hopenet, 6DRepNet): samples with any |angle| above this are dropped.
PROTOCOL_MAX_ABS_DEG = 99.0


@dataclass(eq=False)
class PoseRecord:
    """One labelled face.

    ``image``: the image file (or the ``.npz`` holding it, with ``index`` its row).
    ``R``: ``(3, 3)`` pose matrix in the project convention (``docs/CONVENTIONS.md``), or None
    for yaw-only labels. ``yaw_deg``: the label's yaw in the project convention (set whenever
    the source has a yaw). ``box``: ``(4,)`` protocol crop box ``(x0, y0, x1, y1)`` in image
    pixels, None when the whole image is the crop. ``name``: a stable id, unique in a dataset.
    ``peer_deg``: a peer model's ``(pitch, yaw, roll)`` estimate where the source ships one
    (aflw-yaw-val's ``peer_mediapipe_pose.csv``): not a label, for bias checks only.
    ``points``: ``(K, 3)`` face points ``(x, y, visible)`` in image pixels where the source has
    them (renders: the 21 AFLW-like points, :data:`asgpose.synth.mesh.AFLW21_NAMES`).
    """

    image: Path
    R: np.ndarray | None
    yaw_deg: float | None
    box: np.ndarray | None
    name: str
    index: int | None = None
    peer_deg: np.ndarray | None = None
    points: np.ndarray | None = None

    @property
    def euler_deg(self) -> np.ndarray | None:
        """``(3,)`` (pitch, yaw, roll) of ``R`` in degrees (yaw in [-90, 90]), or None."""
        return None if self.R is None else geometry.matrix_to_euler_deg(self.R)


def keep_within(
    records: list[PoseRecord],
    max_abs_deg: float | None,
    angles_deg: list[np.ndarray | None] | None = None,
) -> list[PoseRecord]:
    """Drop records whose label has any |angle| > ``max_abs_deg`` (None keeps all).

    ``angles_deg``: the source's own (pitch, yaw, roll) per record, when it has them; the
    protocol filters on the raw label, not on angles recomputed from R (those are wrapped).
    """
    if max_abs_deg is None:
        return list(records)
    out = []
    for k, rec in enumerate(records):
        ang = angles_deg[k] if angles_deg is not None else None
        if ang is None:
            ang = rec.euler_deg if rec.R is not None else np.array([rec.yaw_deg or 0.0])
        if np.all(np.abs(np.asarray(ang, dtype=np.float64)) <= max_abs_deg):
            out.append(rec)
    return out


def image_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` of a JPEG or PNG read from its header (fast for 100k files), else decoded."""
    try:
        return _header_size(path)
    except (struct.error, ValueError):  # truncated or odd header: decode instead
        pass
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(f"cannot read image: {path}")
    return int(img.shape[1]), int(img.shape[0])


def _header_size(path: Path) -> tuple[int, int]:
    """JPEG / PNG header -> ``(W, H)``; ValueError when it is neither."""
    with open(path, "rb") as f:
        head = f.read(26)
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if head[:2] == b"\xff\xd8":
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    break
                code = marker[1]
                if code in (0xD8, 0x01) or 0xD0 <= code <= 0xD7:
                    continue
                (length,) = struct.unpack(">H", f.read(2))
                # SOF0..SOF15 except DHT (C4), JPG (C8), DAC (CC) carry the frame size.
                if 0xC0 <= code <= 0xCF and code not in (0xC4, 0xC8, 0xCC):
                    h, w = struct.unpack(">xHH", f.read(5))
                    return int(w), int(h)
                f.seek(length - 2, 1)
    raise ValueError(f"no JPEG/PNG size in the header of {path}")


@lru_cache(maxsize=4)
def _npz_images(path: str) -> np.ndarray:
    with np.load(path) as z:
        return z["image"]


def load_image(record: PoseRecord) -> np.ndarray:
    """The record's image as ``(H, W, 3)`` uint8 **BGR**."""
    if record.index is not None:
        img = np.asarray(_npz_images(str(record.image))[record.index])
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=-1)
        return np.ascontiguousarray(img.astype(np.uint8))
    img = cv2.imread(str(record.image), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read image: {record.image}")
    return img
