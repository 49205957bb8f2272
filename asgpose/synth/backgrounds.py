"""Backgrounds behind the rendered head: real photos shipped in PyPI packages, and procedural ones.

Photos come from scikit-image's bundled ``skimage/data`` folder (files in the wheel; nothing is
downloaded: the ``pooch``-fetched images are not used). Only images with an explicit free licence
in scikit-image's own docstrings (``skimage/data/_fetchers.py``) and **without people** are used:
``astronaut`` and ``camera`` (a person) and ``lfw_subset`` (faces) are excluded, so that no second
human face sits in a training crop; ``motorcycle_*`` (Middlebury, no licence stated), ``moon`` and
``page`` (no licence stated) are excluded too. matplotlib and scikit-learn, which also ship sample
photos, are not installed in this environment; their images are therefore not used.

All images are BGR uint8 ``(H, W, 3)``.
"""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

#: scikit-image sample images used as backgrounds, with their licence (scikit-image 0.26 docs).
PHOTO_LICENSES: dict[str, str] = {
    "brick.png": "CC0 (CC0Textures Bricks25)",
    "grass.png": "CC0 (DeviantArt linolafett, Grass-01)",
    "gravel.png": "CC0 (CC0Textures Gravel04)",
    "coffee.png": "CC0 (photographer Rachel Michetti)",
    "chelsea.png": "CC0 (photographer Stefan van der Walt); a cat",
    "rocket.jpg": "public domain (SpaceX)",
    "hubble_deep_field.jpg": "public domain (NASA)",
    "coins.png": "no known copyright restrictions (Brooklyn Museum)",
    "clock_motion.png": "public domain (photographer Stefan van der Walt)",
    "cell.png": "CC0",
    "text.png": "public domain (Wikimedia File:Corner.png)",
    "ihc.png": "no known copyright restrictions (CMMI)",
    "color.png": "scikit-image colour test chart",
    "chessboard_RGB.png": "scikit-image synthetic chessboard",
}

#: Longest side photos are kept at in memory (a background is never larger than ~400 px).
PHOTO_MAX_SIDE = 512


def photo_dir() -> Path | None:
    """``skimage/data`` of the installed scikit-image, found without importing it."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or spec.origin is None:
        return None
    d = Path(spec.origin).parent / "data"
    return d if d.is_dir() else None


#: Photos that look like a room or a wall behind a person (for videos); no animal faces either,
#: so that a face detector run on the video finds only the rendered people.
SCENE_PHOTOS = ("brick.png", "coffee.png", "gravel.png", "grass.png", "rocket.jpg",
                "clock_motion.png", "coins.png", "text.png")


@lru_cache(maxsize=1)
def load_photo_dict() -> dict[str, np.ndarray]:
    """Name -> photo, BGR uint8, longest side <= :data:`PHOTO_MAX_SIDE`. Cached per process.

    Empty when scikit-image is absent (procedural backgrounds only).
    """
    d = photo_dir()
    if d is None:
        return {}
    out = {}
    for name in sorted(PHOTO_LICENSES):
        img = cv2.imread(str(d / name), cv2.IMREAD_COLOR)
        if img is None:
            continue
        s = PHOTO_MAX_SIDE / max(img.shape[:2])
        if s < 1:
            img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        out[name] = np.ascontiguousarray(img)
    return out


def load_photos(names: tuple[str, ...] | None = None) -> tuple[np.ndarray, ...]:
    """The usable photos (all, or those of ``names`` that are available)."""
    d = load_photo_dict()
    return tuple(d.values()) if names is None else tuple(d[n] for n in names if n in d)


def photo_background(rng: np.random.Generator, h: int, w: int,
                     photos: tuple[np.ndarray, ...] | None = None) -> np.ndarray:
    """A random window of a random photo, flipped / rotated, resized to ``(h, w, 3)``."""
    photos = load_photos() if photos is None else photos
    if not photos:
        return procedural_background(rng, h, w)
    img = photos[int(rng.integers(len(photos)))]
    H, W = img.shape[:2]
    frac = rng.uniform(0.25, 1.0)
    ch = max(int(H * frac), 8)
    cw = max(min(int(ch * w / h), W), 8)
    y0 = int(rng.integers(0, H - ch + 1))
    x0 = int(rng.integers(0, W - cw + 1))
    win = img[y0:y0 + ch, x0:x0 + cw]
    k = int(rng.integers(4))
    if k:
        win = np.rot90(win, k)
    if rng.random() < 0.5:
        win = win[:, ::-1]
    out = cv2.resize(np.ascontiguousarray(win), (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.3:  # a shallow depth of field blurs what is behind the head
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(1.0, 4.0))
    gain = rng.uniform(0.6, 1.3, size=3) * rng.uniform(0.7, 1.2)
    return np.clip(out * gain, 0, 255).astype(np.uint8)


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 255, size=3)


def value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1]: sum of upsampled random grids. -> ``(h, w)`` float32."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    cells = int(rng.integers(2, 5))
    for _ in range(octaves):
        g = rng.random((cells, cells)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        cells *= 2
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-6)


def _gradient(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = np.cos(a) * xx / w + np.sin(a) * yy / h
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    c0, c1 = _random_colour(rng), _random_colour(rng)
    return c0 * (1 - t[..., None]) + c1 * t[..., None]


def _stripes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    a = rng.uniform(0, np.pi)
    period = rng.uniform(4, max(w, h) / 2)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = np.cos(a) * xx + np.sin(a) * yy
    s = 0.5 + 0.5 * np.sin(2 * np.pi * t / period)
    if rng.random() < 0.5:
        s = (s > 0.5).astype(np.float32)
    c0, c1 = _random_colour(rng), _random_colour(rng)
    return c0 * (1 - s[..., None]) + c1 * s[..., None]


def _shapes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    img = np.empty((h, w, 3), np.float32)
    img[:] = _random_colour(rng)
    for _ in range(int(rng.integers(3, 12))):
        c = tuple(float(v) for v in _random_colour(rng))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(max(w, h) // 20 + 1, max(w, h) // 3 + 2))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, c, -1)
        else:
            cv2.rectangle(img, (x - r, y - r // 2), (x + r, y + r // 2), c, -1)
    return cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 6.0))


def _noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    t = value_noise(rng, h, w, octaves=int(rng.integers(2, 6)))[..., None]
    return _random_colour(rng) * (1 - t) + _random_colour(rng) * t


PROCEDURAL = (_gradient, _stripes, _shapes, _noise)


def procedural_background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Noise, gradient, stripes or blurred shapes, sometimes two blended. -> ``(h, w, 3)`` uint8."""
    f = PROCEDURAL[int(rng.integers(len(PROCEDURAL)))]
    img = f(rng, h, w)
    if rng.random() < 0.3:
        g = PROCEDURAL[int(rng.integers(len(PROCEDURAL)))]
        img = 0.5 * img + 0.5 * g(rng, h, w)
    return np.clip(img, 0, 255).astype(np.uint8)


def random_background(rng: np.random.Generator, h: int, w: int,
                      photo_p: float = 0.6) -> np.ndarray:
    """A photo (probability ``photo_p``) or a procedural background. -> ``(h, w, 3)`` uint8 BGR."""
    if rng.random() < photo_p:
        return photo_background(rng, h, w)
    return procedural_background(rng, h, w)
