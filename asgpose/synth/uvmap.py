"""Texture space -> surface: the base-mesh position under every texel of the skin map.

Engine VERSION 6 paints clothing, facial hair, freckles and make-up into each identity's skin
texture; where to paint is decided in 3-D on the rest (unmorphed) base mesh, so a beard region
is "below the mouth, in front of the ears" rather than a hand-drawn UV mask. The map is built
once per asset folder (:func:`surface_positions`); morphs then carry the paint with the skin.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit


@njit(cache=True)
def _fill(uvs, attrs, size, out, hit):
    """Rasterize triangles ``uvs`` ``(F, 3, 2)`` (u right, v down, [0, 1]) into ``out``
    ``(S, S, C)``, interpolating the corner attributes ``attrs`` ``(F, 3, C)``; texel centres
    at ``(i + 0.5) / S`` as the renderer samples them. Marks ``hit`` ``(S, S)``."""
    C = attrs.shape[2]
    for f in range(uvs.shape[0]):
        x0, y0 = uvs[f, 0, 0] * size - 0.5, uvs[f, 0, 1] * size - 0.5
        x1, y1 = uvs[f, 1, 0] * size - 0.5, uvs[f, 1, 1] * size - 0.5
        x2, y2 = uvs[f, 2, 0] * size - 0.5, uvs[f, 2, 1] * size - 0.5
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        lo_x = max(int(np.floor(min(x0, min(x1, x2)))), 0)
        hi_x = min(int(np.ceil(max(x0, max(x1, x2)))), size - 1)
        lo_y = max(int(np.floor(min(y0, min(y1, y2)))), 0)
        hi_y = min(int(np.ceil(max(y0, max(y1, y2)))), size - 1)
        for py in range(lo_y, hi_y + 1):
            for px in range(lo_x, hi_x + 1):
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 < -1e-6 or w1 < -1e-6 or w2 < -1e-6:
                    continue
                for c in range(C):
                    out[py, px, c] = (w0 * attrs[f, 0, c] + w1 * attrs[f, 1, c]
                                      + w2 * attrs[f, 2, c])
                hit[py, px] = True


def dilate_nearest(values: np.ndarray, hit: np.ndarray, texels: int) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Spread ``values`` ``(S, S, C)`` ``texels`` rings past the ``hit`` ``(S, S)`` islands.

    Bilinear lookups and mip levels read a little past an island's edge: painting must reach
    there too, or the seams show the unpainted skin.
    """
    val = np.where(hit[..., None], values, 0.0).astype(np.float32)
    m = hit.astype(np.float32)
    for _ in range(texels):
        num = cv2.blur(val * m[..., None], (3, 3))
        den = cv2.blur(m, (3, 3))
        ring = (den > 0) & (m == 0)
        if not ring.any():
            break
        val[ring] = num[ring] / den[ring, None]
        m = np.where(ring, 1.0, m).astype(np.float32)
    return val, m > 0


def surface_positions(uvs: np.ndarray, corners: np.ndarray, size: int,
                      dilate: int = 4) -> np.ndarray:
    """``(S, S, 3)`` float32 surface point of every texel; NaN where no face maps.

    ``uvs`` ``(F, 3, 2)`` per-corner texture coordinates (v down), ``corners`` ``(F, 3, 3)``
    the corners' positions. Where islands overlap (none in MakeHuman's body map) the last
    face wins.
    """
    out = np.zeros((size, size, 3), np.float32)
    hit = np.zeros((size, size), np.bool_)
    _fill(np.ascontiguousarray(uvs, np.float32), np.ascontiguousarray(corners, np.float32),
          int(size), out, hit)
    out, hit = dilate_nearest(out, hit, dilate)
    out[~hit] = np.nan
    return out
