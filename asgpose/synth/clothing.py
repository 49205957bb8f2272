"""Procedural clothing of engine VERSION 6: a top painted onto the upper body's skin texture.

No garment geometry: the shirt is the skin surface recoloured below a neckline, which costs
nothing at render time, cannot intersect the body and bends with the neck. Necklines and
patterns are functions of the rest base mesh's position under each texel
(:mod:`asgpose.synth.uvmap`); MakeHuman coordinates (dm, x = subject's left, y up, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Necklines and how often they are drawn. "bare": no top (bare shoulders); "hood": a crew
#: neck with a hood lying on the upper back (raised behind the neck); "collar": a shirt collar
#: standing on the neck, in the second colour, over a shallow V.
NECKLINES = ("crew", "vneck", "scoop", "turtleneck", "collar", "hood", "bare")
NECKLINE_P = (0.3, 0.15, 0.1, 0.1, 0.15, 0.14, 0.06)
PATTERNS = ("solid", "stripes", "checks", "print")
PATTERN_P = (0.55, 0.2, 0.1, 0.15)
#: The neck column's axis (dm): necklines are drawn around it.
NECK_AXIS_Z = 0.22
#: (front, back) heights (dm) of each neckline at the midline, and how sharply it falls to the
#: front (the exponent of ``(1 + cos)/2``). The neck base is at about 5.4 in front (the
#: sternal notch) and 5.85 behind (C7); the jaw's underside at 6.0.
_LINES = {"crew": (5.42, 5.85, 1.5), "vneck": (5.42, 5.85, 1.5), "scoop": (5.0, 5.75, 1.0),
          "turtleneck": (5.92, 6.3, 1.2), "collar": (5.55, 6.05, 1.2),
          "hood": (5.42, 6.35, 0.6)}
#: Softness of the neckline's edge (dm): a texel or two at the renders' texture level.
EDGE_DM = 0.025
#: Common clothing colours (BGR, [0, 1]): black, greys, white, navy, denim, brown, olive, beige.
NEUTRALS = ((0.08, 0.08, 0.08), (0.3, 0.3, 0.3), (0.55, 0.55, 0.55), (0.9, 0.9, 0.9),
            (0.35, 0.15, 0.1), (0.55, 0.4, 0.25), (0.15, 0.25, 0.35), (0.2, 0.35, 0.3),
            (0.6, 0.72, 0.8))


@dataclass(frozen=True)
class Clothing:
    """One identity's top."""

    neckline: str  #: one of :data:`NECKLINES`
    color: tuple[float, float, float]  #: BGR [0, 1]
    color2: tuple[float, float, float]  #: second colour (stripes, checks, print, collar)
    pattern: str  #: one of :data:`PATTERNS`
    period_dm: float  #: stripe / check period
    depth_dm: float = 0.0  #: extra depth of the V (vneck, collar)


def _color(rng: np.random.Generator) -> tuple[float, float, float]:
    if rng.random() < 0.55:
        c = np.asarray(NEUTRALS[int(rng.integers(len(NEUTRALS)))])
        c = c * rng.uniform(0.8, 1.15)
    else:
        c = rng.uniform(0.05, 0.9, 3)
    return tuple(float(v) for v in np.clip(c, 0.02, 0.95))


def sample_clothing(rng: np.random.Generator) -> Clothing:
    """A random top: neckline, colours, pattern."""
    neckline = str(rng.choice(NECKLINES, p=NECKLINE_P))
    pattern = str(rng.choice(PATTERNS, p=PATTERN_P))
    return Clothing(neckline=neckline, color=_color(rng), color2=_color(rng), pattern=pattern,
                    period_dm=float(rng.uniform(0.12, 0.5)), depth_dm=float(rng.uniform(0, 0.4)))


def _step(d: np.ndarray) -> np.ndarray:
    """Soft 0 -> 1 as the signed distance ``d`` (dm) crosses 0."""
    return np.clip(0.5 + d / (2.0 * EDGE_DM), 0.0, 1.0)


def neckline_height(pos: np.ndarray, neckline: str) -> np.ndarray:
    """Height (dm) of the neckline above each point ``(..., 3)``, going round the neck."""
    front, back, sharp = _LINES[neckline]
    dx, dz = pos[..., 0], pos[..., 2] - NECK_AXIS_Z
    cos = dz / np.maximum(np.hypot(dx, dz), 1e-6)
    return back + (front - back) * ((1.0 + cos) / 2.0) ** sharp


def cloth_cover(pos: np.ndarray, clothing: Clothing) -> np.ndarray:
    """How much of each point ``(..., 3)`` the top covers, in [0, 1] (NaN positions: 0)."""
    if clothing.neckline == "bare":
        return np.zeros(pos.shape[:-1], np.float32)
    y = pos[..., 1]
    cover = _step(neckline_height(pos, clothing.neckline) - y)
    if clothing.neckline in ("vneck", "collar"):
        # The V: open above a line rising from its point at the front to the sides.
        tip = (4.85 if clothing.neckline == "vneck" else 5.2) - clothing.depth_dm
        front = pos[..., 2] > NECK_AXIS_Z
        v = _step(tip + 1.5 * np.abs(pos[..., 0]) - y)
        cover = np.where(front, np.minimum(cover, v), cover)
    return np.nan_to_num(cover).astype(np.float32)


def cloth_color(pos: np.ndarray, clothing: Clothing, noise: np.ndarray) -> np.ndarray:
    """BGR [0, 1] ``(..., 3)`` of the top at each point; ``noise`` ``(..., 2)`` in [0, 1]:
    a fine fabric grain and a coarse field (prints, folds)."""
    p = np.nan_to_num(pos)
    c1, c2 = np.asarray(clothing.color), np.asarray(clothing.color2)
    per = clothing.period_dm
    if clothing.pattern == "stripes":
        mix = _step(np.sin(2 * np.pi * p[..., 1] / per) * per / 6)
    elif clothing.pattern == "checks":
        a = np.sin(2 * np.pi * p[..., 0] / per) > 0
        b = np.sin(2 * np.pi * p[..., 1] / per) > 0
        mix = 0.5 * a + 0.5 * b  # plaid: two crossing bands, darker where they cross
    elif clothing.pattern == "print":
        mix = (noise[..., 1] > 0.62).astype(np.float64)
    else:
        mix = np.zeros(p.shape[:-1])
    col = c1 * (1.0 - mix[..., None]) + c2 * mix[..., None]
    if clothing.neckline == "collar":
        # The collar band, a shirt's, along the neckline above the top's body.
        band = _step(p[..., 1] - (neckline_height(p, "collar") - 0.22))
        col = col * (1.0 - band[..., None]) + c2 * band[..., None]
    # Grain (+-6 %) and soft folds (+-12 %).
    shade = 1.0 + 0.12 * (noise[..., 1] - 0.5) * 2 + 0.06 * (noise[..., 0] - 0.5) * 2
    return np.clip(col * shade[..., None], 0.0, 1.0)
