"""Textures of the head materials: image files as cached BGRA arrays (transparent texels bled),
and the flat procedural ones the assets lack (eyelash film, teeth and tongue).

Every texture is ``(size, size, 4)`` uint8 BGRA and read-only: the caches hand out one array
to every head instance that uses it.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
from numba import njit

from asgpose.synth import diskcache

#: Opacity (0-255) of the eyelash film.
LASH_ALPHA = 150


def bleed_colors(img: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Spread the colour of opaque texels into the transparent ones (alpha kept).

    Hair and brow maps are black where transparent: bilinear lookups and the blended fringe
    would otherwise darken every card edge.
    """
    out = img.copy()
    mask = (img[..., 3] >= 128).astype(np.float32)
    col = out[..., :3].astype(np.float32) * mask[..., None]
    for _ in range(iterations):
        num = cv2.blur(col, (3, 3))
        den = cv2.blur(mask, (3, 3))
        if not _grow_ring(col, mask, num, den):
            break
    keep = img[..., 3] >= 128
    out[..., :3] = np.where(keep[..., None], img[..., :3],
                            np.clip(col + 0.5, 0, 255).astype(np.uint8))
    return out


@njit(cache=True)
def _grow_ring(col, mask, num, den):
    """One ring of :func:`bleed_colors`, in place: each transparent texel ``mask == 0`` next to
    a filled one (``den > 0``) takes the mean colour ``num / den`` of its filled neighbours and
    becomes filled. Returns whether any texel did. A loop, not numpy's boolean indexing
    (``col[ring] = ...``), which took 60 % of the texture's load; the values are the same."""
    H, W = mask.shape
    grew = False
    for y in range(H):
        for x in range(W):
            d = den[y, x]
            if d > 0 and mask[y, x] == 0:
                for c in range(3):
                    col[y, x, c] = num[y, x, c] / d
                mask[y, x] = 1.0
                grew = True
    return grew


#: Bumped whenever :func:`prepare_texture` changes what it returns: old entries are ignored.
CACHE_FORMAT = 2


def cache_dir() -> Path | None:
    """Where prepared textures are kept between processes (:mod:`asgpose.synth.diskcache`):
    ``$ASGPOSE_SYNTH_CACHE/textures``, else ``~/.cache/asgpose/textures``; None when off."""
    return diskcache.cache_dir("textures")


def _cache_file(path: str, size: int) -> Path | None:
    return diskcache.entry_path("textures", path, CACHE_FORMAT, size)


@functools.lru_cache(maxsize=64)
def load_texture(path: str, size: int) -> np.ndarray:
    """BGRA uint8 ``(size, size, 4)`` of the image file ``path`` (:func:`prepare_texture`),
    cached in the process and on disk (:func:`cache_dir`).

    Every rendering process needs the same ~44 textures, and preparing one (decoding the PNG,
    bleeding its transparent texels at 1024 px) costs ~70 ms: 3 s for each worker of a
    3,000-image ``asgpose synth``, a tenth of its time. The disk entry is the prepared array
    itself, keyed by the file and ``size``, so a hit returns the same bytes.
    """
    got = diskcache.cached(_cache_file(path, size),
                           lambda: {"image": prepare_texture(path, size)},
                           lambda a: (a.get("image") is not None
                                      and a["image"].shape == (size, size, 4)
                                      and a["image"].dtype == np.uint8))
    img = got["image"]
    img.setflags(write=False)
    return img


def prepare_texture(path: str, size: int) -> np.ndarray:
    """BGRA uint8 ``(size, size, 4)``, read-only: the image file, transparent texels bled
    (:func:`bleed_colors`), resized to ``size``. Missing alpha becomes 255."""
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(f"cannot read texture {path}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8)
    if img.shape[2] == 3:
        img = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif (img[..., 3] < 128).any():
        img = bleed_colors(img)
    if img.shape[:2] != (size, size):
        interp = cv2.INTER_AREA if img.shape[0] > size else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
    img = np.ascontiguousarray(img)
    img.setflags(write=False)
    return img


@functools.lru_cache(maxsize=4)
def lash_texture(size: int) -> np.ndarray:
    """The eyelash film: one dark colour at :data:`LASH_ALPHA` (the assets have no lash map)."""
    t = np.empty((size, size, 4), np.uint8)
    t[:] = (18, 20, 24, LASH_ALPHA)
    t.setflags(write=False)
    return t


@functools.lru_cache(maxsize=4)
def mouth_texture(size: int) -> np.ndarray:
    """Flat colours: teeth (left half), tongue (right half)."""
    t = np.empty((size, size, 4), np.uint8)
    t[:, : size // 2] = (200, 215, 225, 255)
    t[:, size // 2:] = (90, 90, 170, 255)
    t.setflags(write=False)
    return t
