"""Light that the head itself blocks (engine VERSION 9): cast shadows and ambient occlusion.

Real photos show the nose's shadow on the cheek, the brows' over the eyes, the hair's on the
forehead and the chin's on the neck, and creases (eye sockets, nostrils, under the chin) darker
than the open cheek under the same light. Without them a render's shading follows only the
surface normal, and light direction reads as a pose cue that real faces do not give.

Both are per-vertex shares of light in [0, 1], blended over each triangle by the rasterizer
(:func:`asgpose.synth.raster.rasterize`'s ``light_visibility`` and ``ambient_occlusion``):

- :func:`light_visibility`: for each directional light, an orthographic depth map of the
  mesh seen from the light (:func:`~asgpose.synth.raster.depth_map`, the camera's own
  visibility pass with its alpha test, so hair strands cast strands, not cards) and a
  percentage-closer test of each vertex against it: soft-edged shadows at a cost of one
  depth pass per light.
- :func:`ambient_occlusion`: the same test from :data:`AO_DIRECTIONS` directions spread over
  the sphere, cosine-weighted over each vertex's hemisphere. It depends on the shape alone, so
  the engine computes it once per identity in the head frame.

Pure functions of the geometry: no randomness.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from asgpose.synth.raster import closer_share, depth_map

#: Side of a shadow map (pixels). The map spans the mesh's extent across the light: a head with
#: shoulders (~0.5 m) at 192 px is ~2.6 mm per pixel, enough for the nose's and brows' shadows
#: at the crops' 128 px.
SHADOW_MAP = 192
#: Side of an ambient-occlusion map (coarser: occlusion varies slowly over the surface).
AO_MAP = 96
#: Directions of the ambient-occlusion test (a Fibonacci sphere).
AO_DIRECTIONS = 32
#: Lights that cast shadows: the first ones only (the scene's key light). Fill and rim lights
#: are weaker and wider in real rooms, so their shadows are soft enough to leave out, and
#: each map costs ~2 ms (AMD EPYC, one thread) against a ~11 ms render.
SHADOW_LIGHTS = 1
#: A vertex is lit when nothing in the map is nearer the light than it by more than a bias of
#: this many map pixels, plus :data:`SLOPE_BIAS` pixels per unit of the surface's depth slope
#: toward the light (tan of the angle between its normal and the light): the vertex's own
#: surface, sloped away from the light, must not shadow it from the next map pixel.
BIAS_PIXELS = 1.0
SLOPE_BIAS = 2.0
#: The slope term stops here (grazing light: the Lambert term is about 0 there anyway).
MAX_SLOPE = 6.0
#: Half-width (pixels) of the percentage-closer window: 1 -> 3 x 3 taps.
PCF_RADIUS = 1


def light_frame(direction: np.ndarray) -> np.ndarray:
    """Rows of a right-handed frame that looks along ``-direction`` ``(3,)`` (from the light
    toward the scene), as the camera frame looks along +z: ``(3, 3)``, last row ``-d``."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    f = -d
    # The cross products written out: np.cross costs 70 us per call on 3-vectors, as much as
    # the rest of a shadow map's set-up; the arithmetic is the same.
    if abs(f[1]) < 0.9:  # helper (0, 1, 0)
        a = np.array([f[2], 0.0, -f[0]])
    else:  # helper (1, 0, 0)
        a = np.array([0.0, -f[2], f[1]])
    a /= np.linalg.norm(a)
    b = np.array([f[1] * a[2] - f[2] * a[1], f[2] * a[0] - f[0] * a[2],
                  f[0] * a[1] - f[1] * a[0]])
    return np.stack([a, b, f])


def fibonacci_directions(n: int) -> np.ndarray:
    """``(n, 3)`` unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@njit(cache=True)
def _bounds_xy(P, ids):
    """``(x_lo, y_lo, x_hi, y_hi)`` of the rows ``ids`` of ``P`` ``(V, 3)`` (all rows when
    ``ids`` is empty). One pass: numpy's strided ``P[:, :2].min(axis=0)`` cost a quarter of a
    shadow map."""
    lo_x = lo_y = np.inf
    hi_x = hi_y = -np.inf
    n = ids.shape[0] if ids.shape[0] > 0 else P.shape[0]
    for k in range(n):
        i = ids[k] if ids.shape[0] > 0 else k
        x, y = P[i, 0], P[i, 1]
        if x < lo_x:
            lo_x = x
        if x > hi_x:
            hi_x = x
        if y < lo_y:
            lo_y = y
        if y > hi_y:
            hi_y = y
    return lo_x, lo_y, hi_x, hi_y


@njit(cache=True)
def _pcf(P, cos, depth, scale, cx, cy, radius, bias_pixels, slope_bias, max_slope):
    """Share of the ``(2r+1)^2`` map pixels around each light-frame point ``P`` ``(V, 3)``
    (map pixel ``P[:, :2] * scale + (cx, cy)``, key ``-P[:, 2]``) whose ``depth`` is not nearer
    the light than the point by more than its bias: ``bias_pixels`` plus ``slope_bias`` per unit
    of the surface's slope toward the light (from ``cos`` ``(V,)``, capped at ``max_slope``),
    in map pixels."""
    V = P.shape[0]
    out = np.ones(V, np.float32)
    for i in range(V):
        c = cos[i]
        slope = min(np.sqrt(max(1.0 - c * c, 0.0)) / max(c, 1e-6), max_slope)
        limit = -P[i, 2] + (bias_pixels + slope_bias * slope) / scale
        out[i] = closer_share(depth, P[i, 0] * scale + cx, P[i, 1] * scale + cy, limit, radius)
    return out


_ALL = np.zeros(0, np.int64)


def _light_map(direction: np.ndarray, verts: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
               face_mat: np.ndarray, textures: np.ndarray, mat_params: np.ndarray, size: int,
               extent: np.ndarray | None):
    """The light frame ``L`` ``(3, 3)``, the vertices in it ``P`` ``(V, 3)``, the map's scale and
    ``K`` ``(4,)`` (map pixel ``P[:, :2] * scale + K[2:]``), and its depth ``(size, size)``."""
    L = light_frame(direction)
    P = np.asarray(verts, np.float64) @ L.T
    ids = _ALL if extent is None else np.ascontiguousarray(extent, np.int64)
    lo_x, lo_y, hi_x, hi_y = _bounds_xy(P, ids)
    scale = (size - 3) / max(float(max(hi_x - lo_x, hi_y - lo_y)), 1e-9)
    K = np.array([scale, scale, 1.0 - scale * lo_x, 1.0 - scale * lo_y])
    depth = depth_map(P, faces, uvs, face_mat, textures, mat_params, K, size, size)
    return L, P, scale, K, depth


def visibility_from(direction: np.ndarray, verts: np.ndarray, normals: np.ndarray,
                    faces: np.ndarray, uvs: np.ndarray, face_mat: np.ndarray,
                    textures: np.ndarray, mat_params: np.ndarray, size: int = SHADOW_MAP,
                    extent: np.ndarray | None = None) -> np.ndarray:
    """``(V,)`` float32 share of a directional light from ``direction`` ``(3,)`` (toward the
    light) that reaches each vertex of ``verts`` ``(V, 3)``, whose unit ``normals`` ``(V, 3)``
    set the slope bias. Mesh arrays as
    :func:`~asgpose.synth.raster.rasterize`. ``extent``: the vertex ids whose bounding box the
    map spans (default all: a vertex outside it is lit)."""
    L, P, scale, K, depth = _light_map(direction, verts, faces, uvs, face_mat, textures,
                                       mat_params, size, extent)
    cos = np.abs(np.asarray(normals, np.float64) @ (L[2]))
    return _pcf(P, cos, depth, scale, K[2], K[3], PCF_RADIUS, BIAS_PIXELS, SLOPE_BIAS,
                MAX_SLOPE)


def shadow_map(direction: np.ndarray, verts: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
               face_mat: np.ndarray, textures: np.ndarray, mat_params: np.ndarray,
               size: int = SHADOW_MAP, extent: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The depth map of a directional light from ``direction`` ``(3,)`` over ``verts``
    ``(V, 3)`` (mesh arrays as :func:`visibility_from`) and its parameters, for the renderer to
    test every pixel against (``rasterize(..., shadow_map=)``, engine VERSION 11) with
    :func:`visibility_from`'s window and biases.

    Returns ``depth`` ``(size, size)`` float64 and ``params`` ``(16,)`` float64: the light
    frame's rows (9), ``scale, cx, cy`` (map pixel of a light-frame point ``p``:
    ``p[:2] * scale + (cx, cy)``), :data:`BIAS_PIXELS`, :data:`SLOPE_BIAS`, :data:`MAX_SLOPE`
    and :data:`PCF_RADIUS`.
    """
    L, _, scale, K, depth = _light_map(direction, verts, faces, uvs, face_mat, textures,
                                       mat_params, size, extent)
    params = np.concatenate([L.ravel(), [scale, K[2], K[3], BIAS_PIXELS, SLOPE_BIAS,
                                         MAX_SLOPE, PCF_RADIUS]])
    return depth, params


def light_visibility(directions: np.ndarray, verts: np.ndarray, normals: np.ndarray,
                     faces: np.ndarray,
                     uvs: np.ndarray, face_mat: np.ndarray, textures: np.ndarray,
                     mat_params: np.ndarray, size: int = SHADOW_MAP,
                     extent: np.ndarray | None = None) -> np.ndarray:
    """``(V, L)`` float32: :func:`visibility_from` for the first ``SHADOW_LIGHTS`` of
    ``directions`` ``(L, 3)``, and 1 (unshadowed) for the rest."""
    dirs = np.atleast_2d(np.asarray(directions, np.float64))
    out = np.ones((len(verts), len(dirs)), np.float32)
    for k, d in enumerate(dirs[:SHADOW_LIGHTS]):
        out[:, k] = visibility_from(d, verts, normals, faces, uvs, face_mat, textures,
                                    mat_params, size, extent)
    return out


def ambient_occlusion(verts: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                      uvs: np.ndarray, face_mat: np.ndarray, textures: np.ndarray,
                      mat_params: np.ndarray, n_directions: int = AO_DIRECTIONS,
                      size: int = AO_MAP) -> np.ndarray:
    """``(V,)`` float32 share of a uniform sky that reaches each vertex: the visibility from
    ``n_directions`` directions weighted by their cosine with the vertex normal ``normals``
    ``(V, 3)`` over its hemisphere. 1 on an open convex surface; a vertex without a normal
    (none of its faces) gets 1."""
    dirs = fibonacci_directions(n_directions)
    n = np.asarray(normals, np.float64)
    num = np.zeros(len(verts))
    den = np.zeros(len(verts))
    for d in dirs:
        w = np.clip(n @ d, 0.0, None)
        if not w.any():
            continue
        v = visibility_from(d, verts, n, faces, uvs, face_mat, textures, mat_params, size)
        num += w * v
        den += w
    return np.where(den > 0, num / np.maximum(den, 1e-12), 1.0).astype(np.float32)
