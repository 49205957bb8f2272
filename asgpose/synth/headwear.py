"""Headwear of engine VERSION 8: beanies, caps and headphones, as geometry on the head.

Issue 22 item 3 asks for caps, hats and headphones, which AFLW shows and the renders lacked.
They are meshes built per identity from its morphed skin, so they take the renderer's depth
test, light and occlusion of face points like any other part (the 2-D occluders of
:mod:`~asgpose.synth.occluders` cannot hide behind the head). Everything here is MakeHuman
coordinates (dm, x = the subject's left, y up, z forward) and pure numpy.

* ``"beanie"``: the scalp above a rim (low on the forehead, at the ears behind) pushed out by
  the fabric's thickness, with a slouch toward the crown; the hair above the rim is dropped
  (it is inside the hat).
* ``"cap"``: a thinner crown with a brim from the front rim, tilted down.
* ``"headphones"``: a band over the hair from ear to ear and two cups over the ears.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("beanie", "cap", "headphones")
KIND_P = (0.4, 0.35, 0.25)
#: Share of identities with headwear (AFLW shows caps and hats on a few percent of faces,
#: driver-monitoring and webcam footage headphones more often; rare enough to leave most
#: foreheads and ears bare).
HEADWEAR_P = 0.18
#: The ears' own geometry would swell into fins under the fabric: skin within this distance
#: (dm) of an ear's centre stays out of the crown.
EAR_CLEAR_DM = 0.42
#: Common fabric colours (BGR, [0, 1]), drawn half the time; else any colour.
_FABRICS = ((0.06, 0.06, 0.07), (0.25, 0.25, 0.26), (0.5, 0.5, 0.5), (0.85, 0.85, 0.85),
            (0.35, 0.15, 0.08), (0.12, 0.12, 0.45), (0.15, 0.3, 0.2), (0.55, 0.65, 0.75))


@dataclass(frozen=True)
class Headwear:
    """One identity's headwear."""

    kind: str  #: one of :data:`KINDS`
    color: tuple[float, float, float]  #: BGR [0, 1]
    color2: tuple[float, float, float]  #: stripes, the band's padding, the cups' rims
    stripes: bool  #: horizontal bands (knits) in ``color2``
    rim_front: float  #: front rim height, as a fraction from the brows (0) to the crown (1)
    rim_back_dm: float  #: back rim height above the ears' centres
    thickness_dm: float
    slouch_dm: float  #: extra height at the crown (beanies)
    brim_dm: float  #: brim length (caps)
    brim_tilt_deg: float  #: brim slope below horizontal (caps)


@dataclass
class Part:
    """A mesh to append to an instance: vertices (V, 3), faces (F, 3) local ids, per-corner
    uvs (F, 3, 2) into ``texture`` (S, S, 4) BGRA, and how it is shaded."""

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture: np.ndarray
    specular: float
    shininess: float
    back_color: tuple[float, float, float] | None


def _color(u: np.ndarray) -> tuple[float, float, float]:
    """A fabric colour from four uniforms: a common one half the time, else any colour."""
    if u[0] < 0.5:
        return tuple(float(c) for c in _FABRICS[int(u[1] * len(_FABRICS))])
    return tuple(float(c) for c in 0.05 + 0.85 * u[1:4])


def sample_headwear(rng: np.random.Generator) -> Headwear | None:
    """None for most identities, else a random :class:`Headwear`. Always 17 draws, so that
    whatever is drawn after it does not depend on the outcome."""
    u = rng.random(17)
    if u[0] >= HEADWEAR_P:
        return None
    kind = KINDS[min(int(np.searchsorted(np.cumsum(KIND_P), u[1], side="right")), 2)]
    beanie = kind == "beanie"
    return Headwear(
        kind=kind, color=_color(u[9:13]), color2=_color(u[13:17]),
        stripes=bool(beanie and u[2] < 0.3),
        rim_front=float(0.12 + 0.3 * u[3]) if beanie else float(0.3 + 0.15 * u[3]),
        rim_back_dm=float(-0.05 + 0.35 * u[4]),
        thickness_dm=float(0.07 + 0.08 * u[5]) if beanie else float(0.03 + 0.03 * u[5]),
        slouch_dm=float(0.25 * u[6] ** 2) if beanie else 0.0,
        brim_dm=float(0.55 + 0.25 * u[7]), brim_tilt_deg=float(5.0 + 20.0 * u[8]))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _texture(color, color2, stripes: bool, rng_seed: int, size: int = 64) -> np.ndarray:
    """A fabric texture: the colour with a little knit noise, bands of ``color2`` along v."""
    rng = np.random.default_rng(rng_seed)
    base = np.empty((size, size, 3))
    base[:] = color
    if stripes:
        band = (np.arange(size) // (size // 8)) % 2 == 1
        base[band] = color2
    base *= 1.0 + 0.08 * rng.standard_normal((size, size, 1))
    tex = np.empty((size, size, 4), np.uint8)
    tex[..., :3] = np.clip(base * 255.0, 0, 255).astype(np.uint8)
    tex[..., 3] = 255
    return tex


def rim_height(z: np.ndarray, front: tuple[float, float], back: tuple[float, float]) -> np.ndarray:
    """Height of the hat's rim plane above the point ``z``: a line through the (z, y) points
    ``front`` and ``back``, so that the rim is low at the back and higher on the forehead."""
    (zf, yf), (zb, yb) = front, back
    return yb + (yf - yb) * (np.asarray(z) - zb) / (zf - zb)


@dataclass(frozen=True)
class HeadAnchors:
    """Where the headwear sits on one morphed head (MakeHuman coordinates, dm)."""

    brow_y: float  #: the brows' centres
    brow_z: float
    crown_y: float  #: the skin's top
    back_z: float  #: the skull's back at the ears' height
    ear_l: np.ndarray  #: (3,) the ears' centres
    ear_r: np.ndarray


def anchors(skin: np.ndarray, named: dict[str, np.ndarray], ear_l: np.ndarray,
            ear_r: np.ndarray) -> HeadAnchors:
    """:class:`HeadAnchors` of skin vertices ``(V, 3)`` and named landmark positions."""
    brow = 0.5 * (named["left_brow_center"] + named["right_brow_center"])
    ears_y = 0.5 * (ear_l[1] + ear_r[1])
    above = skin[:, 1] > ears_y
    return HeadAnchors(brow_y=float(brow[1]), brow_z=float(brow[2]),
                       crown_y=float(skin[:, 1].max()), back_z=float(skin[above, 2].min()),
                       ear_l=np.asarray(ear_l, np.float64), ear_r=np.asarray(ear_r, np.float64))


def _rim(hw: Headwear, a: HeadAnchors) -> tuple[tuple[float, float], tuple[float, float]]:
    front = (a.brow_z, a.brow_y + hw.rim_front * (a.crown_y - a.brow_y))
    back = (a.back_z, 0.5 * (a.ear_l[1] + a.ear_r[1]) + hw.rim_back_dm)
    return front, back


def inside_crown(points: np.ndarray, hw: Headwear, a: HeadAnchors) -> np.ndarray:
    """``(N,)`` bool: points above the rim plane (under a beanie or a cap's crown)."""
    if hw.kind == "headphones":
        return np.zeros(len(points), bool)
    front, back = _rim(hw, a)
    return points[:, 1] > rim_height(points[:, 2], front, back)


def crown(skin: np.ndarray, normals: np.ndarray, faces: np.ndarray, hw: Headwear,
          a: HeadAnchors, seed: int) -> Part:
    """The crown of a beanie or cap: skin faces wholly above the rim (not at the ears), their
    vertices pushed out along the normals by the thickness, plus the slouch at the top."""
    up = inside_crown(skin, hw, a)
    for ear in (a.ear_l, a.ear_r):
        up &= np.linalg.norm(skin - ear, axis=1) > EAR_CLEAR_DM
    keep = up[faces].all(axis=1)
    ids, local = np.unique(faces[keep], return_inverse=True)
    p = skin[ids].astype(np.float64)
    front, back = _rim(hw, a)
    h = p[:, 1] - rim_height(p[:, 2], front, back)
    h = np.clip(h / max(float(h.max()), 1e-6), 0.0, 1.0)
    out = p + normals[ids] * hw.thickness_dm
    out[:, 1] += hw.slouch_dm * h ** 2
    out[:, 2] -= 0.5 * hw.slouch_dm * h ** 2  # slouches fall to the back
    f = local.reshape(-1, 3)
    # u around the head, v from the crown down: knit bands run around it.
    u = 0.5 + np.arctan2(p[:, 0], p[:, 2] - 0.5 * (a.brow_z + a.back_z)) / (2 * np.pi)
    v = 1.0 - h
    uv = np.stack([u, v], axis=1)[f].astype(np.float32)
    tex = _texture(hw.color, hw.color2, hw.stripes, seed)
    shiny = (0.04, 6.0) if hw.kind == "beanie" else (0.15, 12.0)
    return Part(out, f.astype(np.int64), uv, tex, *shiny, back_color=(0.04, 0.04, 0.05))


def brim(crown_part: Part, hw: Headwear, a: HeadAnchors, seed: int, n: int = 14) -> Part:
    """A cap's brim: a strip from the crown's lowest front points outward and down, widest at
    the front and narrowing to nothing at +-75 degrees around the head."""
    p = crown_part.vertices
    cz = 0.5 * (a.brow_z + a.back_z)
    az = np.arctan2(p[:, 0], p[:, 2] - cz)
    edges = np.linspace(-np.radians(75), np.radians(75), n + 1)
    inner = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (az >= lo) & (az < hi)
        if not sel.any():
            continue
        inner.append(p[sel][np.argmin(p[sel, 1])])
    inner = np.asarray(inner)
    th = np.arctan2(inner[:, 0], inner[:, 2] - cz)
    tilt = np.radians(hw.brim_tilt_deg)
    radial = _unit(np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=1))
    d = radial * np.cos(tilt) + np.array([0.0, -np.sin(tilt), 0.0])
    length = hw.brim_dm * np.clip(np.cos(th * 90.0 / 75.0), 0.0, 1.0) ** 0.7
    outer = inner + d * length[:, None] + np.array([0.0, -0.01, 0.0])
    verts = np.concatenate([inner, outer])
    m = len(inner)
    faces = []
    for k in range(m - 1):
        faces += [(k, k + 1, m + k), (k + 1, m + k + 1, m + k)]
    faces = np.asarray(faces, np.int64)
    uv = np.full((len(faces), 3, 2), 0.5, np.float32)
    tex = _texture(hw.color, hw.color2, False, seed + 1)
    return Part(verts, faces, uv, tex, 0.15, 12.0, back_color=None)


def _tube(path: np.ndarray, side: np.ndarray, width: float, depth: float,
          outward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed box section swept along ``path`` (N, 3): ``width`` along ``side`` (3,), ``depth``
    along the per-point ``outward`` (N, 3). Returns vertices (4N, 3) and faces."""
    w = 0.5 * width * side
    rings = np.stack([path - w, path + w, path + w + depth * outward,
                      path - w + depth * outward], axis=1)  # (N, 4, 3)
    n = len(path)
    faces = []
    for i in range(n - 1):
        for j in range(4):
            a, b = 4 * i + j, 4 * i + (j + 1) % 4
            faces += [(a, b, b + 4), (a, b + 4, a + 4)]
    return rings.reshape(-1, 3), np.asarray(faces, np.int64)


def headphones(points: np.ndarray, hw: Headwear, a: HeadAnchors, seed: int,
               n: int = 24) -> Part:
    """A band over ``points`` (the head's skin and hair, (N, 3)) from ear to ear in the ears'
    plane, and a cup over each ear."""
    centre = 0.5 * (a.ear_l + a.ear_r)
    half = 0.5 * float(np.linalg.norm(a.ear_l - a.ear_r))
    near = np.abs(points[:, 2] - centre[2]) < 0.3
    top = float(points[near, 1].max()) if near.any() else a.crown_y
    cup_gap, cup_depth, cup_r = 0.1, 0.22, 0.4
    rx = half + cup_gap + cup_depth
    ry = top - centre[1] + 0.06
    phi = np.linspace(np.radians(12), np.radians(168), n)
    path = centre + np.stack([rx * np.cos(phi), ry * np.sin(phi), np.zeros_like(phi)], axis=1)
    outward = _unit(np.stack([np.cos(phi) / rx, np.sin(phi) / ry, np.zeros_like(phi)], axis=1))
    bv, bf = _tube(path, np.array([0.0, 0.0, 1.0]), 0.3, 0.09, outward)
    verts, faces = [bv], [bf]
    off = len(bv)
    ang = np.linspace(0, 2 * np.pi, 17)[:-1]
    for s, ear in ((1.0, a.ear_l), (-1.0, a.ear_r)):
        x_in = ear[0] + s * cup_gap
        ring = np.stack([np.zeros_like(ang), cup_r * np.sin(ang), cup_r * np.cos(ang)], axis=1)
        ring += np.array([0.0, ear[1], ear[2]])
        inner = ring + np.array([x_in, 0.0, 0.0])
        outer = ring * np.array([0.0, 1.0, 1.0]) + np.array([x_in + s * cup_depth, 0.0, 0.0])
        outer[:, 1:] = ear[1:] + 0.85 * (outer[:, 1:] - ear[1:])
        cap_c = np.array([x_in + s * cup_depth, ear[1], ear[2]])
        v = np.concatenate([inner, outer, cap_c[None]])
        m = len(ang)
        f = []
        for k in range(m):
            k2 = (k + 1) % m
            f += [(k, k2, m + k2), (k, m + k2, m + k), (m + k, m + k2, 2 * m)]
        verts.append(v)
        faces.append(np.asarray(f, np.int64) + off)
        off += len(v)
    verts = np.concatenate(verts)
    faces = np.concatenate(faces)
    uv = np.full((len(faces), 3, 2), 0.5, np.float32)
    tex = _texture(hw.color, hw.color2, False, seed + 2)
    return Part(verts, faces, uv, tex, 0.45, 40.0, back_color=None)


def build_parts(skin: np.ndarray, normals: np.ndarray, faces: np.ndarray, hair: np.ndarray,
                hw: Headwear, a: HeadAnchors, seed: int) -> list[Part]:
    """The parts of ``hw`` on a head: skin vertices (V, 3) with their unit normals, the skin
    faces the crown may use (F, 3), and the hair's vertices (H, 3) (the band goes over them)."""
    if hw.kind == "headphones":
        return [headphones(np.concatenate([skin, hair]), hw, a, seed)]
    c = crown(skin, normals, faces, hw, a, seed)
    return [c, brim(c, hw, a, seed)] if hw.kind == "cap" else [c]
