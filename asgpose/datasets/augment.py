"""Training augmentation (the paper's: random crop/shift, zoom, noise, colour jitter, blur).

numpy + OpenCV only, so the synthetic-data pipeline can reuse it; every random draw comes from
the ``numpy.random.Generator`` passed in, so a seeded generator gives identical output.
Images are ``(H, W, 3)`` uint8 BGR; boxes ``(4,)`` ``(x0, y0, x1, y1)``.

Horizontal flip (optional) mirrors the crop and maps the label with :func:`flip_pose`:
mirroring the image is ``x -> -x``, i.e. ``P = diag(-1, 1, 1)`` on the landmarks
``L = s A M`` (``A = R^T``). With the mirrored (left/right relabelled) face ``P M``,
``P L = s (P A P)(P M)``, so ``A' = P A P`` and ``R' = P R P``: yaw and roll change sign,
pitch is kept (``P Rz(r) Ry(y) Rx(p) P = Rz(-r) Ry(-y) Rx(p)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from asgpose import crop as cropping
from asgpose import geometry


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges and probabilities. Geometric: ``shift`` (max box-centre shift, fraction of the box
    size), ``zoom`` (box scale range). Photometric: each applied with its probability."""

    shift: float = 0.1
    zoom: tuple[float, float] = (0.8, 1.2)
    flip: bool = False
    jitter_p: float = 0.8
    brightness: float = 0.2
    contrast: float = 0.3
    saturation: float = 0.3
    channel_gain: float = 0.1
    blur_p: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    noise_p: float = 0.3
    noise_std: tuple[float, float] = (2.0, 10.0)


def flip_pose(R: np.ndarray) -> np.ndarray:
    """Label of the mirrored image: ``F R F``, ``F = diag(-1, 1, 1)``. ``(..., 3, 3)``."""
    return geometry.mirror_x(R)


def jitter_box(
    box: np.ndarray,
    rng: np.random.Generator,
    shift: float = 0.1,
    zoom: tuple[float, float] = (0.8, 1.2),
) -> np.ndarray:
    """Random shift (``U(-shift, shift)`` of the box size per axis) and scale ``U(*zoom)``."""
    x0, y0, x1, y1 = np.asarray(box, dtype=np.float64)
    w, h = x1 - x0, y1 - y0
    dx, dy = rng.uniform(-shift, shift, size=2)
    s = rng.uniform(*zoom)
    cx, cy = 0.5 * (x0 + x1) + dx * w, 0.5 * (y0 + y1) + dy * h
    return np.array([cx - 0.5 * s * w, cy - 0.5 * s * h, cx + 0.5 * s * w, cy + 0.5 * s * h])


def color_jitter(
    img: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.2,
    contrast: float = 0.3,
    saturation: float = 0.3,
    channel_gain: float = 0.1,
) -> np.ndarray:
    """Brightness (additive, fraction of 255), contrast, saturation, per-channel gain."""
    b = rng.uniform(-brightness, brightness) * 255.0
    c = rng.uniform(1 - contrast, 1 + contrast)
    s = rng.uniform(1 - saturation, 1 + saturation)
    g = rng.uniform(1 - channel_gain, 1 + channel_gain, size=3).astype(np.float32)
    x = img.astype(np.float32) * g
    gray = x @ np.array([0.114, 0.587, 0.299], np.float32)  # BGR luma weights
    x = gray[..., None] + s * (x - gray[..., None])
    x = (x - gray.mean()) * c + gray.mean() + b
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Isotropic Gaussian blur of standard deviation ``sigma`` pixels."""
    return cv2.GaussianBlur(
        img, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma), borderType=cv2.BORDER_REFLECT
    )


def gaussian_noise(img: np.ndarray, rng: np.random.Generator, std: float) -> np.ndarray:
    """Additive i.i.d. Gaussian pixel noise of ``std`` grey levels."""
    n = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(std)
    return np.clip(img.astype(np.float32) + n + 0.5, 0, 255).astype(np.uint8)


def photometric(img: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Colour jitter, blur and noise, each with its probability in ``cfg``."""
    if rng.random() < cfg.jitter_p:
        img = color_jitter(img, rng, cfg.brightness, cfg.contrast, cfg.saturation, cfg.channel_gain)
    if rng.random() < cfg.blur_p:
        img = gaussian_blur(img, rng.uniform(*cfg.blur_sigma))
    if rng.random() < cfg.noise_p:
        img = gaussian_noise(img, rng, rng.uniform(*cfg.noise_std))
    return img


def augment_sample(
    image: np.ndarray,
    box: np.ndarray | None,
    R: np.ndarray,
    size: int,
    rng: np.random.Generator,
    cfg: AugmentConfig = AugmentConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Image + protocol box + label -> augmented ``(size, size, 3)`` crop and its label.

    ``box`` None: the whole image. The flip mirrors the crop about the box centre, which is
    exactly the crop of the mirrored image with the mirrored box.
    """
    box = jitter_box(cropping.box_or_image(box, image), rng, cfg.shift, cfg.zoom)
    out = cropping.crop(image, box, size)
    R = np.asarray(R, dtype=np.float64)
    if cfg.flip and rng.random() < 0.5:
        out = np.ascontiguousarray(out[:, ::-1])
        R = flip_pose(R)
    return photometric(out, rng, cfg), R
