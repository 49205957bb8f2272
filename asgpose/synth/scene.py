"""Scene randomisation: lights, the camera, where the head sits, and how the crop is framed.

All sampling is explicit in a ``numpy.random.Generator``; nothing here renders.

Framing (the crop the model learns from) uses the runtime's own functions in ``asgpose.crop``:

* ``"landmark"``: ``crop.landmark_crop_box`` of the visible face points (the FSA-Net protocol
  crop the benchmarks use);
* ``"detector"``: a simulated face-detector box, jittered (scale +-10 %, centre +-7 % of its side),
  turned into the crop by ``crop.crop_box_from_detection`` exactly as the runtime does. The clean
  simulated box is the one that ``crop_box_from_detection`` maps onto the square hull of the
  landmark crop, so both framings agree on average and differ by the detector's noise and the
  square aspect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from asgpose import crop
from asgpose.synth.camera import Camera

#: Nominal sensor of the virtual camera; only its aspect and field of view matter, because the
#: renderer draws the crop directly (``Camera.crop``).
SENSOR_WH = (640, 480)


@dataclass(frozen=True)
class LightingParams:
    """What :func:`sample_lighting` drew; ``to_lighting`` builds the renderer's ``Lighting``."""

    ambient: np.ndarray  # (3,) BGR
    directions: np.ndarray  # (L, 3) camera frame, surface -> light
    colors: np.ndarray  # (L, 3) BGR
    specular: float

    def to_lighting(self):
        from asgpose.synth.render import Lighting

        return Lighting(ambient=tuple(float(v) for v in self.ambient),
                        directions=self.directions.astype(np.float32),
                        colors=self.colors.astype(np.float32), specular=float(self.specular))


def _tint(rng: np.random.Generator, strength: float) -> np.ndarray:
    """A BGR colour near white: warm (tungsten) to cool (daylight shade), sometimes coloured."""
    if rng.random() < 0.1:  # coloured light (stage, dashboard, screens)
        c = rng.uniform(0.3, 1.0, 3)
        return c / c.max()
    k = rng.uniform(-1, 1) * strength  # > 0 warm, < 0 cool
    c = np.array([1.0 - 0.35 * max(k, 0), 1.0 - 0.1 * abs(k), 1.0 - 0.35 * max(-k, 0)])
    return c / c.max()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def sample_lighting(rng: np.random.Generator) -> LightingParams:
    """Ambient + 1 to 3 directional lights (key, fill, sometimes a rim light) with specular.

    Ranges raised in engine VERSION 3: the centre of the renders' crops had a median grey level
    of 90 (10th percentile 42) against 130 (78) on real AFLW photos
    (``experiments/compare_domains.py``).
    """
    ambient = rng.uniform(0.15, 0.6) * _tint(rng, 0.5)
    n = int(rng.choice([1, 2, 3], p=[0.35, 0.45, 0.2]))
    dirs, cols = [], []
    # Key light: in front of the face (z < 0 points back toward the camera), anywhere around.
    key = _unit(np.array([rng.uniform(-1.6, 1.6), rng.uniform(-1.4, 1.0), -1.0]))
    dirs.append(key)
    cols.append(rng.uniform(0.6, 1.2) * _tint(rng, 1.0))
    for i in range(1, n):
        if i == 2 or rng.random() < 0.25:  # rim light from behind the head, to one side
            d = _unit(np.array([rng.choice([-1, 1]) * rng.uniform(0.8, 2), rng.uniform(-1, 0.3),
                                rng.uniform(0.2, 1.0)]))
        else:  # fill light on the other side of the key
            d = _unit(np.array([-np.sign(key[0]) * rng.uniform(0.3, 1.5), rng.uniform(-0.8, 0.6),
                                -1.0]))
        dirs.append(d)
        cols.append(rng.uniform(0.1, 0.6) * _tint(rng, 1.0))
    return LightingParams(ambient=ambient, directions=np.asarray(dirs), colors=np.asarray(cols),
                          specular=float(rng.uniform(0.2, 1.6)))


#: Share of VERSION 8 samples whose light is matched to their background (the rest keep the
#: studio lights above: real photos have both).
BACKGROUND_LIGHT_P = 0.7


def match_background(params: LightingParams, background: np.ndarray,
                     rng: np.random.Generator) -> LightingParams:
    """Light that agrees with the ``background`` (H, W, 3) uint8 BGR behind the head
    (issue 22 item 4): the room that lights a face is the one seen behind it.

    A first-order spherical-harmonic reading of the background: its mean colour tints the
    ambient (the zeroth band), and its luminance-weighted centroid places a light from behind
    the head on the bright side, in the colour of that side (the first band; a rim light, as
    windows and lamps behind a subject give). Always the same draws from ``rng``.
    """
    u = rng.random(4)
    if u[0] >= BACKGROUND_LIGHT_P:
        return params
    import cv2

    small = cv2.resize(background, (8, 8), interpolation=cv2.INTER_AREA).astype(np.float64)
    small /= 255.0  # (8, 8, 3) block means
    mean = small.reshape(-1, 3).mean(axis=0)
    lum = small @ np.array([0.114, 0.587, 0.299])  # BGR weights
    # The ambient becomes partly the room's colour, at the room's brightness.
    w = 0.25 + 0.5 * u[1]
    level = float(np.sum(params.ambient)) / 3.0
    room = mean / max(float(mean.max()), 1e-3)
    ambient = (1 - w) * params.ambient + w * level * room * (0.6 + 0.8 * float(lum.mean()))
    g = np.linspace(-1.0, 1.0, 8)
    total = max(float(lum.sum()), 1e-6)
    cx, cy = float((lum.sum(axis=0) * g).sum() / total), float((lum.sum(axis=1) * g).sum() / total)
    side = np.abs(np.array([cx, cy])).max()
    dirs, cols = params.directions, params.colors
    if side > 0.05:  # a bright side: a rim light from behind the head, toward it
        d = _unit(np.array([4.0 * cx, 4.0 * cy, 0.6]))
        weights = np.clip(lum * (g[None, :] * cx + g[:, None] * cy), 0, None)[..., None]
        tint = (small * weights).sum(axis=(0, 1)) / max(float(weights.sum()), 1e-6)
        col = (0.2 + 0.6 * u[2]) * tint / max(float(tint.max()), 1e-3) * min(1.0, 3 * side)
        dirs = np.concatenate([dirs, d[None]])
        cols = np.concatenate([cols, col[None]])
    return LightingParams(ambient=ambient, directions=dirs, colors=cols,
                          specular=params.specular)


#: Camera-to-head distance range (m), sampled log-uniform. The yaw error depends on it: the v3
#: model turned renders seen from 0.4 m 4.0 deg too far at |yaw| 30-60 and from 3 m 2.3 deg too
#: little (experiments/bias_by_distance.py). Training on 0.5-4 m instead (engine VERSION 5, session
#: 4) left that curve where it was and real yaw no better (EXPERIMENTS.md, "Recipe v5"), so the
#: range stays, covering driver-monitoring cameras as well as photos.
HEAD_DISTANCE_M = (0.35, 2.5)


def sample_camera(rng: np.random.Generator, sensor_wh: tuple[int, int] = SENSOR_WH
                  ) -> tuple[Camera, np.ndarray]:
    """A pinhole camera (focal length, i.e. field of view, varies) and the head centre in it.

    Field of view 25-95 deg horizontal (tele to wide driver-monitoring lenses); head distance
    :data:`HEAD_DISTANCE_M`, log-uniform; the head centre anywhere in the central 85 % of the
    frame, so off-centre heads are seen obliquely (the renderer's apparent-pose label accounts
    for it). Returns ``(camera, t)`` with ``t`` ``(3,)`` metres.
    """
    from asgpose.synth.camera import perspective_camera

    w, h = sensor_wh
    fov = float(rng.uniform(25.0, 95.0))
    cam = perspective_camera(w, h, fov)
    dist = float(np.exp(rng.uniform(*np.log(HEAD_DISTANCE_M))))
    # Keep the whole head (radius ~0.12 m) in the frame at close range.
    half_w = np.tan(np.deg2rad(fov) / 2) * dist
    room = max(0.0, 1.0 - 0.15 / max(half_w, 1e-6))
    u = cam.cx + rng.uniform(-0.85, 0.85) * room * w / 2
    v = cam.cy + rng.uniform(-0.85, 0.85) * room * h / 2
    ray = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    t = dist * ray / np.linalg.norm(ray)
    return cam, t


#: Detector-box jitter: relative scale and centre shift (fraction of the side), both uniform.
DETECTOR_SCALE_JITTER = 0.10
DETECTOR_SHIFT_JITTER = 0.07


def clean_detection_box(face_box: np.ndarray) -> np.ndarray:
    """The noise-free simulated detector box of a face (``(4,)`` visible-face-point box).

    It is the box that ``crop.crop_box_from_detection`` maps onto the square hull of
    ``crop.landmark_crop_box``: so the calibrated runtime framing and the protocol framing agree.
    """
    lm = crop.expand_box(face_box, crop.LANDMARK_MARGIN)
    side = max(lm[2] - lm[0], lm[3] - lm[1]) / crop.DETECTION_SCALE
    cx = 0.5 * (lm[0] + lm[2]) - crop.DETECTION_SHIFT[0] * side * crop.DETECTION_SCALE
    cy = 0.5 * (lm[1] + lm[3]) - crop.DETECTION_SHIFT[1] * side * crop.DETECTION_SCALE
    return np.array([cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2])


def jitter_detection_box(box: np.ndarray, rng: np.random.Generator,
                         scale_jitter: float = DETECTOR_SCALE_JITTER,
                         shift_jitter: float = DETECTOR_SHIFT_JITTER) -> np.ndarray:
    """A detector's noise: side x U(1 +- scale_jitter), centre + U(+- shift_jitter) x side."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    w, h = x1 - x0, y1 - y0
    s = rng.uniform(1 - scale_jitter, 1 + scale_jitter)
    cx = 0.5 * (x0 + x1) + rng.uniform(-shift_jitter, shift_jitter) * w
    cy = 0.5 * (y0 + y1) + rng.uniform(-shift_jitter, shift_jitter) * h
    # Detectors also vary in aspect a little (YuNet boxes are ~1.1-1.3 x taller than wide).
    a = rng.uniform(0.9, 1.25)
    hw, hh = 0.5 * w * s / np.sqrt(a), 0.5 * h * s * np.sqrt(a)
    return np.array([cx - hw, cy - hh, cx + hw, cy + hh])


FRAMINGS = ("landmark", "detector")


def sample_crop_box(points: np.ndarray, rng: np.random.Generator,
                    detector_p: float = 0.5) -> tuple[np.ndarray, str, np.ndarray | None]:
    """The crop box of a face, framed like the protocol or like the runtime's detector path.

    ``points``: ``(K, 2)`` face points in full-frame pixels, NaN where hidden.
    Returns ``(crop_box, framing, detection_box_or_None)``.
    """
    # crop.landmark_box drops points with x < 0 (AFLW's "missing" marker); a synthetic face may
    # reach past the frame's left edge, so frame in coordinates shifted to positive x and shift
    # the box back (every crop function here commutes with translation).
    off = np.array([FRAME_OFFSET, FRAME_OFFSET])
    p = np.asarray(points, dtype=np.float64) + off
    o4 = np.r_[off, off]
    if rng.random() < detector_p:
        det = jitter_detection_box(clean_detection_box(crop.landmark_box(p)), rng)
        return crop.crop_box_from_detection(det) - o4, "detector", det - o4
    return crop.landmark_crop_box(p) - o4, "landmark", None


#: Shift (pixels) that makes every plausible face point positive before calling asgpose.crop.
FRAME_OFFSET = 1.0e5
