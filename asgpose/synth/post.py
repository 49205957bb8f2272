"""Image effects applied to rendered crops: camera, optics and sensor, including the NIR look.

Every effect is a small pure function of a BGR uint8 image ``(H, W, 3)`` (plus its parameters);
:func:`random_effects` draws a plausible chain of them. The effects run on the final crop
(~128 px), so each costs well under a millisecond.
"""

from __future__ import annotations

import cv2
import numpy as np


def color_jitter(img: np.ndarray, brightness: float = 1.0, contrast: float = 1.0,
                 saturation: float = 1.0, gamma: float = 1.0,
                 white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """Per-channel gains (white balance x brightness), saturation about the grey, contrast about
    the mean grey, then gamma.

    The first three are linear, so they fold into one 3x4 colour matrix (``cv2.transform``,
    saturating to uint8); gamma is a lookup table.
    """
    g = np.asarray(white_balance, np.float64) * brightness
    w = np.array([0.114, 0.587, 0.299]) * g  # grey of the gained image, BGR weights
    m = float(np.dot(cv2.mean(img)[:3], w))  # its mean
    M = np.zeros((3, 4))
    M[:, :3] = contrast * (saturation * np.diag(g) + (1.0 - saturation) * w[None, :])
    M[:, 3] = (1.0 - contrast) * m
    out = cv2.transform(img, M)
    if gamma != 1.0:
        lut = (255.0 * (np.arange(256) / 255.0) ** gamma + 0.5).astype(np.uint8)
        out = cv2.LUT(out, lut)
    return out


def to_gray(img: np.ndarray) -> np.ndarray:
    """Plain grey, kept 3-channel (the network input is always 3 channels)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)


def nir_look(img: np.ndarray, rng: np.random.Generator, mask: np.ndarray | None = None,
             eyes: np.ndarray | None = None, eye_radius: float = 0.0) -> np.ndarray:
    """Near-infrared driver-camera look: grey, bright skin, dark pupils, active-illuminator falloff.

    Skin reflects strongly at 850-940 nm, so it comes out bright and flat; the red channel is the
    closest visible proxy. Irises lose their colour and pupils stay dark. ``mask``: ``(H, W)`` head
    coverage; ``eyes``: ``(E, 2)`` eye centres in pixels (pupils darkened there).
    """
    x = img.astype(np.float32)
    w = np.array([rng.uniform(0.0, 0.15), rng.uniform(0.15, 0.35), 0.0], np.float32)
    w[2] = 1.0 - w[0] - w[1]
    g = x @ w
    if mask is not None:
        skin = mask.astype(np.float32)
        g = g * (1.0 + rng.uniform(0.1, 0.5) * skin)  # bright, low-contrast skin
    g = np.clip(g / 255.0, 0, 1) ** rng.uniform(0.6, 1.1)
    h, wd = g.shape
    # The illuminator sits next to the lens: light falls off toward the frame edges.
    yy, xx = np.mgrid[0:h, 0:wd].astype(np.float32)
    r2 = ((xx - wd / 2) / wd) ** 2 + ((yy - h / 2) / h) ** 2
    g = g * (1.0 - rng.uniform(0.0, 0.9) * r2)
    if eyes is not None and eye_radius > 0.5:
        for ex, ey in np.asarray(eyes, dtype=np.float64).reshape(-1, 2):
            if np.isfinite(ex) and np.isfinite(ey):
                cv2.circle(g, (int(round(ex)), int(round(ey))), max(int(eye_radius), 1),
                           float(rng.uniform(0.02, 0.12)), -1, lineType=cv2.LINE_AA)
    c = rng.uniform(0.9, 1.5)
    g = np.clip(0.5 + c * (g - 0.5) + rng.uniform(-0.1, 0.1), 0, 1)
    g8 = (g * 255 + 0.5).astype(np.uint8)
    return cv2.cvtColor(g8, cv2.COLOR_GRAY2BGR)


def motion_blur(img: np.ndarray, length: float, angle_deg: float) -> np.ndarray:
    """Linear motion blur: a line kernel of ``length`` pixels at ``angle_deg``."""
    k = max(int(np.ceil(length)) | 1, 3)
    ker = np.zeros((k, k), np.float32)
    c = k // 2
    a = np.deg2rad(angle_deg)
    dx, dy = np.cos(a) * length / 2, np.sin(a) * length / 2
    p0 = (int(round(c - dx)), int(round(c - dy)))
    p1 = (int(round(c + dx)), int(round(c + dy)))
    cv2.line(ker, p0, p1, 1.0, 1, lineType=cv2.LINE_AA)
    ker /= max(float(ker.sum()), 1e-6)
    return cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)


def defocus(img: np.ndarray, radius: float) -> np.ndarray:
    """Out-of-focus blur: a disc kernel of ``radius`` pixels."""
    r = max(float(radius), 0.5)
    k = int(np.ceil(r)) * 2 + 1
    ker = np.zeros((k, k), np.float32)
    cv2.circle(ker, (k // 2, k // 2), int(round(r)), 1.0, -1, lineType=cv2.LINE_AA)
    ker /= max(float(ker.sum()), 1e-6)
    return cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)


def gaussian_noise(img: np.ndarray, sigma: float, rng: np.random.Generator,
                   colour: bool = True) -> np.ndarray:
    """Additive sensor noise of std ``sigma`` (0-255 units), per channel or luminance only."""
    h, w = img.shape[:2]
    shape = (h, w, 3) if colour else (h, w, 1)
    n = rng.standard_normal(size=shape, dtype=np.float32)
    n *= sigma
    out = img.astype(np.float32)
    out += n
    return np.clip(out, 0, 255, out=out).astype(np.uint8)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """JPEG round trip at ``quality`` (block artefacts of streamed / stored frames)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        return img
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def low_resolution(img: np.ndarray, factor: float) -> np.ndarray:
    """Down- then up-sample by ``factor`` < 1: a small, far face upscaled to the crop size."""
    h, w = img.shape[:2]
    sw, sh = max(int(w * factor), 4), max(int(h * factor), 4)
    small = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def random_effects(img: np.ndarray, rng: np.random.Generator, mask: np.ndarray | None = None,
                   eyes: np.ndarray | None = None, eye_radius: float = 0.0,
                   nir_p: float = 0.15, gray_p: float = 0.1) -> tuple[np.ndarray, dict]:
    """A random chain: colour -> (NIR | grey) -> resolution -> blur -> noise -> JPEG.

    Returns the image and a dict of what was applied (for the sample's metadata). The blur and
    resolution losses were made rarer in engine VERSION 3: with training's own blur on top,
    the renders' 10th-percentile sharpness (variance of the Laplacian) was 31 against 280 on
    real AFLW crops (``experiments/compare_domains.py``).
    """
    info: dict = {}
    u = rng.random()
    if u < nir_p:
        img = nir_look(img, rng, mask=mask, eyes=eyes, eye_radius=eye_radius)
        info["look"] = "nir"
    else:
        img = color_jitter(img, brightness=rng.uniform(0.6, 1.35), contrast=rng.uniform(0.7, 1.3),
                           saturation=rng.uniform(0.5, 1.4), gamma=rng.uniform(0.7, 1.4),
                           white_balance=tuple(rng.uniform(0.8, 1.2, 3)))
        if u < nir_p + gray_p:
            img = to_gray(img)
            info["look"] = "gray"
        else:
            info["look"] = "color"
    if rng.random() < 0.2:
        f = float(rng.uniform(0.3, 0.85))
        img = low_resolution(img, f)
        info["lowres"] = round(f, 3)
    b = rng.random()
    if b < 0.1:
        length = float(rng.uniform(2, 9))
        img = motion_blur(img, length, float(rng.uniform(0, 180)))
        info["motion_blur"] = round(length, 2)
    elif b < 0.2:
        r = float(rng.uniform(0.7, 2.5))
        img = defocus(img, r)
        info["defocus"] = round(r, 2)
    if rng.random() < 0.5:
        s = float(rng.uniform(1, 12))
        img = gaussian_noise(img, s, rng, colour=info["look"] == "color" and rng.random() < 0.5)
        info["noise"] = round(s, 2)
    if rng.random() < 0.5:
        q = int(rng.integers(25, 95))
        img = jpeg(img, q)
        info["jpeg"] = q
    return img, info
