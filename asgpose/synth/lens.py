"""Radial lens distortion of the synthetic camera (engine VERSION 10).

Real webcams and driver-monitoring lenses bend straight lines: barrel distortion squeezes the
image toward the frame's edges, so an off-centre face is compressed along the radius. The
renderer is a pinhole camera, so VERSION 10 warps its crops afterwards.

Model: Fitzgibbon's one-parameter division model, in normalised image coordinates
``x = ((u - cx) / fx, (v - cy) / fy)``,

    x_undistorted = x_distorted / (1 + k * |x_distorted|^2)

It has closed forms both ways (a remap needs distorted -> pinhole, the face points need
pinhole -> distorted). ``k < 0`` is barrel distortion, ``k > 0`` pincushion. Strength is
drawn as the radial scale at the frame's corner, ``1 + k * r_corner^2`` (0.9: the corner
shows the scene at 90 % of the pinhole radius).

The label stays the apparent pose: distortion moves and squeezes the face's image, not the
line of sight along which the camera sees the head.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from asgpose import crop as crop_mod
from asgpose.synth.camera import Camera

#: Share of samples with a distorted lens; the rest are corrected lenses (phones correct
#: in the ISP), rendered exactly as VERSION 9.
DISTORTED_P = 0.5
#: Barrel distortion at the frame corner, as ``1 - scale``: up to 3 % for a 25 deg tele, up to
#: 12 % for a 95 deg wide lens (uncorrected webcam and cabin-camera lenses are in that range);
#: mild pincushion (up to 1 %) for any lens.
CORNER_BARREL = (0.03, 0.12)
CORNER_PINCUSHION = 0.01
FOV_RANGE = (25.0, 95.0)


@dataclass(frozen=True)
class Distortion:
    """Division-model coefficient ``k`` of one camera (normalised coordinates)."""

    k: float

    def corner_scale(self, cam: Camera) -> float:
        """Radial scale ``r_distorted / r_pinhole`` at ``cam``'s frame corner."""
        return 1.0 + self.k * corner_radius(cam) ** 2


def corner_radius(cam: Camera) -> float:
    """Normalised radius of the frame corner of ``cam``."""
    return float(np.hypot(0.5 * cam.width / cam.fx, 0.5 * cam.height / cam.fy))


def sample_distortion(rng: np.random.Generator, cam: Camera) -> Distortion | None:
    """A lens for ``cam``: None (corrected) with probability ``1 - DISTORTED_P``, else barrel
    distortion growing with the field of view, or mild pincushion."""
    if rng.random() >= DISTORTED_P:
        return None
    fov = float(np.degrees(2.0 * np.arctan(0.5 * cam.width / cam.fx)))
    w = float(np.clip((fov - FOV_RANGE[0]) / (FOV_RANGE[1] - FOV_RANGE[0]), 0.0, 1.0))
    most = CORNER_BARREL[0] + w * (CORNER_BARREL[1] - CORNER_BARREL[0])
    delta = float(rng.uniform(-most, CORNER_PINCUSHION))
    return Distortion(k=delta / corner_radius(cam) ** 2)


def _normalised(p: np.ndarray, cam: Camera) -> np.ndarray:
    return np.stack([(p[..., 0] - cam.cx) / cam.fx, (p[..., 1] - cam.cy) / cam.fy], axis=-1)


def _pixels(x: np.ndarray, cam: Camera) -> np.ndarray:
    return np.stack([x[..., 0] * cam.fx + cam.cx, x[..., 1] * cam.fy + cam.cy], axis=-1)


def undistort_points(p: np.ndarray, cam: Camera, d: Distortion) -> np.ndarray:
    """Distorted full-frame pixels ``(..., 2)`` -> the pinhole camera's pixels ``(..., 2)``.

    Where ``1 + k r^2 <= 0`` (far outside any frame, barrel only) the point is NaN."""
    x = _normalised(np.asarray(p, np.float64), cam)
    s = 1.0 + d.k * (x ** 2).sum(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(s > 0, x / s, np.nan)
    return _pixels(out, cam)


def distort_points(p: np.ndarray, cam: Camera, d: Distortion) -> np.ndarray:
    """Pinhole full-frame pixels ``(..., 2)`` -> the distorted camera's pixels; NaN stays NaN.

    Solves ``r_u (1 + k r_d^2) = r_d`` for the root that goes to ``r_u`` as ``k -> 0``; past
    the fold of pincushion distortion (``4 k r_u^2 > 1``, far outside any frame) the point is
    NaN."""
    x = _normalised(np.asarray(p, np.float64), cam)
    ru = np.sqrt((x ** 2).sum(axis=-1, keepdims=True))
    disc = 1.0 - 4.0 * d.k * ru ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        # 2 / (1 + sqrt(disc)) is the small root's scale r_d / r_u, stable at k r_u -> 0.
        scale = np.where(disc >= 0, 2.0 / (1.0 + np.sqrt(np.maximum(disc, 0.0))), np.nan)
    return _pixels(x * scale, cam)


def _inverse_affine(A: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Full-frame pixels of crop pixels ``q`` ``(..., 2)`` under the crop affine ``A``."""
    return np.stack([(q[..., 0] - A[0, 2]) / A[0, 0], (q[..., 1] - A[1, 2]) / A[1, 1]], axis=-1)


def _affine(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.stack([A[0, 0] * p[..., 0] + A[0, 2], A[1, 1] * p[..., 1] + A[1, 2]], axis=-1)


@dataclass(frozen=True)
class CropWarp:
    """How a distorted ``size`` crop of ``box`` is made from a pinhole crop of ``source_box``.

    ``map_x``, ``map_y``: ``(size, size)`` float32 pixel of the pinhole crop that each output
    pixel shows (``cv2.remap``'s maps).
    """

    box: np.ndarray  #: (4,) the distorted frame's crop box
    size: int
    source_box: np.ndarray  #: (4,) box of the pinhole frame that covers the crop
    source_size: int
    map_x: np.ndarray
    map_y: np.ndarray

    def apply(self, image: np.ndarray, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
        """The pinhole crop ``(source_size, source_size[, C])`` warped to the distorted crop."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=border)

    def points(self, q: np.ndarray, cam: Camera, d: Distortion) -> np.ndarray:
        """Pinhole-crop pixels ``(..., 2)`` -> distorted-crop pixels (NaN stays NaN)."""
        A_src = crop_mod.crop_affine(self.source_box, self.source_size)
        full = distort_points(_inverse_affine(A_src, np.asarray(q, np.float64)), cam, d)
        return _affine(crop_mod.crop_affine(self.box, self.size), full)


#: The pinhole crop is rendered at most this many times the output's side (a crop reaching
#: far past a wide lens's frame corner would otherwise ask for a huge source).
MAX_SOURCE_SCALE = 2.0


def _source_of(xn: np.ndarray, yn: np.ndarray, d: Distortion) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole normalised coordinates seen at distorted ones ``xn`` ``(W,)`` x ``yn`` ``(H,)``
    (a grid) -> two ``(H, W)`` arrays; NaN where the model has no inverse."""
    s = 1.0 + d.k * (xn[None, :] ** 2 + yn[:, None] ** 2)
    if d.k < 0:
        s = np.where(s > 0, s, np.nan)
    return xn[None, :] / s, yn[:, None] / s


def crop_warp(box: np.ndarray, size: int, cam: Camera, d: Distortion) -> CropWarp:
    """The warp of the distorted crop ``box`` (full-frame pixels) at ``size``: the pinhole box
    that its pixels come from (plus a pixel of border for bilinear taps), the size that renders
    that box at the output's pixel pitch, and the remap tables."""
    box = np.asarray(box, np.float64)
    A = crop_mod.crop_affine(box, size)
    j = np.arange(size, dtype=np.float64)
    xn = ((j - A[0, 2]) / A[0, 0] - cam.cx) / cam.fx  # normalised coordinates of the columns
    yn = ((j - A[1, 2]) / A[1, 1] - cam.cy) / cam.fy  # and of the rows
    ux, uy = _source_of(xn, yn, d)
    ok = np.isfinite(ux)
    if not ok.any():
        raise ValueError("the crop lies wholly outside the lens's model")
    lo = np.array([np.nanmin(ux), np.nanmin(uy)]) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    hi = np.array([np.nanmax(ux), np.nanmax(uy)]) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    # The source keeps the output's pixel pitch on each axis (a protocol box may be
    # non-square), so the pinhole crop is rendered as VERSION 9 would render this box.
    pitch = np.array([box[2] - box[0], box[3] - box[1]]) / size
    need = (hi - lo) / pitch + 2.0  # pixels, plus one each side for the bilinear taps
    source_size = int(min(np.ceil(need.max()), MAX_SOURCE_SCALE * size))
    half = 0.5 * source_size * pitch
    centre = 0.5 * (lo + hi)
    source_box = np.r_[centre - half, centre + half]
    B = crop_mod.crop_affine(source_box, source_size)
    # Source pixel = B (f u + c): one multiply-add per axis on the normalised grid.
    mx = (ux * (B[0, 0] * cam.fx) + (B[0, 0] * cam.cx + B[0, 2])).astype(np.float32)
    my = (uy * (B[1, 1] * cam.fy) + (B[1, 1] * cam.cy + B[1, 2])).astype(np.float32)
    if not ok.all():  # out of the model: a border pixel, and black outside the frame anyway
        mx[~ok] = my[~ok] = -1.0e4
    return CropWarp(box=box, size=int(size), source_box=source_box, source_size=source_size,
                    map_x=mx, map_y=my)


def warp_render(pinhole, warp: CropWarp, cam: Camera, d: Distortion,
                background: np.ndarray | None = None):
    """A :class:`~asgpose.synth.render.RenderResult` rendered on black through
    ``warp.source_box`` -> the same render seen through the distorted lens, over
    ``background`` ``(size, size, 3)`` uint8 (None: black).

    The pinhole render is premultiplied (colour over black), so it and its coverage warp
    alike and composite after. The background is not warped: it is a random photo or
    pattern with no geometry of its own to keep. The label ``R`` stays the apparent pose.
    ``camera`` becomes the pinhole camera of the distorted box, which is only a local
    approximation of the lens.
    """
    from dataclasses import replace

    premult = warp.apply(pinhole.image.astype(np.float32), cv2.BORDER_CONSTANT)
    alpha = warp.apply(pinhole.alpha.astype(np.float32), cv2.BORDER_CONSTANT)
    out = premult
    if background is not None:
        out = premult + (1.0 - alpha[..., None]) * np.asarray(background, np.float32)
    image = np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def move(q):
        return None if q is None else warp.points(q, cam, d)

    lms = pinhole.landmarks_2d
    names = list(lms)
    pts = move(pinhole.face_points_2d)
    vis = np.isfinite(pts).all(axis=1)
    box = (np.r_[pts[vis].min(axis=0), pts[vis].max(axis=0)] if vis.any()
           else np.full(4, np.nan))
    return replace(pinhole, image=image, alpha=alpha, face_points_2d=pts,
                   face_points_all_2d=move(pinhole.face_points_all_2d),
                   landmarks_2d=dict(zip(names, move(np.array(list(lms.values())).reshape(-1, 2)),
                                         strict=True)),
                   head_center_2d=move(pinhole.head_center_2d), face_box=box,
                   camera=cam.crop(warp.box, warp.size))
