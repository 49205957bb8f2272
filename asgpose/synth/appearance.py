"""Faces as varied as real ones (engine VERSION 6): per-identity paint on the skin texture.

In order of what real photos show most and the 15 CC0 skin maps lack: facial hair (stubble,
moustache, goatee, beards), skin tones beyond the maps (a recolour), freckles and age marks,
make-up (lipstick, blush, eye shadow), and hair colours beyond the hair maps' own.

:func:`sample_look` draws a :class:`Look` (small, picklable); :func:`paint_skin` applies it to
a skin map with the surface position of every texel (:mod:`asgpose.synth.uvmap`), so that
regions are defined on the head in 3-D by the base mesh's landmarks (:class:`FaceRegions`).
Painting is deterministic in the look (its noise comes from ``Look.noise_seed``). Positions are
MakeHuman's rest coordinates (dm, x = subject's left, y up, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit

from asgpose.synth.clothing import Clothing, cloth_color, cloth_cover, sample_clothing

FACIAL_HAIR = ("none", "stubble", "moustache", "goatee", "beard", "full")
#: Natural hair colours, BGR [0, 1]: black, dark brown, brown, light brown, dark blond, blond,
#: auburn, red, grey, white.
HAIR_COLORS = ((0.04, 0.04, 0.05), (0.07, 0.1, 0.15), (0.12, 0.19, 0.28), (0.22, 0.32, 0.45),
               (0.3, 0.45, 0.6), (0.5, 0.7, 0.85), (0.1, 0.18, 0.38), (0.12, 0.3, 0.62),
               (0.5, 0.5, 0.52), (0.82, 0.84, 0.85))
HAIR_COLOR_P = (0.2, 0.2, 0.15, 0.1, 0.07, 0.06, 0.05, 0.03, 0.09, 0.05)


@dataclass(frozen=True)
class FaceRegions:
    """Landmark positions of the rest base mesh that place the paint (dm)."""

    eye_y: float  #: eye corners' height
    brow_y: float
    nose_y: float  #: nose tip
    subnasale_y: float
    mouth_y: float
    mouth_half: float  #: half the mouth corners' distance
    menton_y: float
    ear_x: float  #: ear region centroid, |x|
    ear_z: float
    front_z: float  #: the face's front (nose tip z)


def face_regions(named: dict[str, np.ndarray], ear: np.ndarray) -> FaceRegions:
    """From named base-mesh landmark positions (``(3,)`` each) and an ear centroid ``(3,)``."""
    return FaceRegions(
        eye_y=float(named["left_eye_outer"][1]), brow_y=float(named["left_brow_center"][1]),
        nose_y=float(named["nose_tip"][1]), subnasale_y=float(named["subnasale"][1]),
        mouth_y=float(named["mouth_left"][1]), mouth_half=float(abs(named["mouth_left"][0])),
        menton_y=float(named["menton"][1]), ear_x=float(abs(ear[0])), ear_z=float(ear[2]),
        front_z=float(named["nose_tip"][2]))


@dataclass(frozen=True)
class Look:
    """What one identity's appearance draws beyond VERSION 5's (the same person, restyled)."""

    skin_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)  #: BGR multipliers of the skin
    facial_hair: str = "none"  #: one of :data:`FACIAL_HAIR`
    facial_hair_density: float = 0.0  #: opacity of its strands, [0, 1]
    hair_color: tuple[float, float, float] | None = None  #: BGR; None: the hair map's own
    facial_hair_color: tuple[float, float, float] = (0.06, 0.08, 0.1)
    freckles: float = 0.0  #: density, [0, 1]
    age_marks: float = 0.0  #: density, [0, 1]
    lipstick: tuple[float, float, float] | None = None
    blush: float = 0.0  #: strength, [0, 1]
    eye_shadow: tuple[float, float, float] | None = None
    noise_seed: int = 0
    clothing: Clothing | None = field(default=None)


def _tone(rng: np.random.Generator) -> tuple[float, float, float]:
    """Skin tone recolour: lightness (0.6-1.25) and warmth; 30 % keep the map's own tone."""
    if rng.random() < 0.3:
        return (1.0, 1.0, 1.0)
    light = float(np.exp(rng.uniform(np.log(0.6), np.log(1.25))))
    warm = float(rng.normal(0.0, 0.06))  # > 0: redder/yellower, < 0: paler, pinker-blue
    return (light * (1.0 - warm), light * (1.0 + 0.2 * warm), light * (1.0 + warm))


def sample_look(rng: np.random.Generator, gender: float, age: float) -> Look:
    """A random look for an identity of MakeHuman ``gender`` (0 female .. 1 male) and ``age``
    (0.35 ~ 17 years .. 1 ~ 90): facial hair mostly on men, make-up mostly on women, age marks
    with age, grey hair with age."""
    tone = _tone(rng)
    male = rng.random() < gender
    hair_kind, density = "none", 0.0
    if male and rng.random() < 0.6:
        hair_kind = str(rng.choice(FACIAL_HAIR[1:], p=(0.35, 0.12, 0.13, 0.2, 0.2)))
        density = float(rng.uniform(0.45, 0.95))
    hair_color = None
    if rng.random() < 0.65:
        p = np.asarray(HAIR_COLOR_P)
        p[-2:] *= 1.0 + 6.0 * max(age - 0.6, 0.0)  # greyer with age
        k = int(rng.choice(len(HAIR_COLORS), p=p / p.sum()))
        hair_color = tuple(float(v) for v in np.asarray(HAIR_COLORS[k]) * rng.uniform(0.85, 1.15))
    beard = np.asarray(hair_color if hair_color is not None else HAIR_COLORS[1])
    beard = tuple(float(v) for v in np.clip(beard * rng.uniform(0.6, 1.0), 0.02, 0.9))
    freckles = float(rng.uniform(0.2, 1.0)) if rng.random() < 0.15 else 0.0
    marks = float(rng.uniform(0.2, 1.0) * min(max(age - 0.5, 0.0) * 2.5, 1.0))
    lipstick = shadow = None
    blush = 0.0
    if not male and rng.random() < 0.45:
        lipstick = tuple(float(v) for v in rng.uniform((0.15, 0.05, 0.35), (0.45, 0.3, 0.75)))
        blush = float(rng.uniform(0.0, 0.6))
        if rng.random() < 0.5:
            shadow = tuple(float(v) for v in rng.uniform(0.1, 0.6, 3))
    return Look(skin_gain=tone, facial_hair=hair_kind, facial_hair_density=density,
                hair_color=hair_color, facial_hair_color=beard, freckles=freckles,
                age_marks=marks, lipstick=lipstick, blush=blush, eye_shadow=shadow,
                noise_seed=int(rng.integers(2**31)), clothing=sample_clothing(rng))


# ---------------------------------------------------------------------------------------------
# Regions (soft masks in [0, 1] over positions (..., 3); NaN positions give 0)


def _smooth(d: np.ndarray, width: float) -> np.ndarray:
    """Soft 0 -> 1 as ``d`` crosses 0 over ``width``."""
    u = np.clip(0.5 + d / width, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _front(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """In front of the ears (the face and jaw, not the neck's back or the scalp)."""
    return _smooth(pos[..., 2] - (r.ear_z + 0.15), 0.2)


def lips_mask(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """The lips: a band about the mouth line, narrowing to the corners."""
    u = np.abs(pos[..., 0]) / max(r.mouth_half, 1e-6)
    half = 0.1 * np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0))  # lip thickness (dm) above and below
    return np.nan_to_num(_smooth(half - np.abs(pos[..., 1] - r.mouth_y), 0.03) * _front(pos, r))


def facial_hair_mask(pos: np.ndarray, r: FaceRegions, kind: str) -> np.ndarray:
    """Where facial hair of ``kind`` grows: always below the eyes' level minus a margin, in
    front of the ears, never on the lips."""
    if kind == "none":
        return np.zeros(pos.shape[:-1])
    x, y = np.abs(pos[..., 0]), pos[..., 1]
    u = x / max(r.ear_x, 1e-6)  # 0 at the midline, 1 at the ears
    span = r.eye_y - r.mouth_y
    mouth_w = r.mouth_half + 0.12
    # Moustache: above the upper lip, below the nose, about the mouth's width.
    moustache = (_smooth(r.subnasale_y - 0.02 - y, 0.04) * _smooth(y - (r.mouth_y + 0.06), 0.04)
                 * _smooth(mouth_w - x, 0.06))
    # Chin: below the lower lip down under the chin.
    chin = _smooth(r.mouth_y - 0.08 - y, 0.05) * _smooth(y - (r.menton_y - 0.3), 0.1)
    goatee = chin * _smooth(mouth_w - x, 0.08)
    # Beard: the jaw up the cheeks to a line rising from the mouth corners to the sideburns,
    # down under the jaw (to a line falling from the chin to below the ear lobes).
    top = r.mouth_y + span * (0.15 + 0.6 * np.clip(u, 0, 1) ** 1.5)
    low = (r.menton_y - 0.35) + (0.55 + 0.35) * np.clip(u, 0, 1) ** 2
    beard = _smooth(top - y, 0.08) * _smooth(y - low, 0.12) * _smooth(1.05 - u, 0.1)
    masks = {"stubble": np.maximum(beard, moustache), "moustache": moustache,
             "goatee": np.maximum(goatee, moustache), "beard": np.maximum(beard, moustache),
             "full": np.maximum(np.maximum(beard, moustache), chin)}
    m = masks[kind]
    if kind in ("beard", "stubble"):
        m = np.maximum(m, chin)
    m = m * _front(pos, r) * (1.0 - lips_mask(pos, r))
    return np.nan_to_num(m)


def cheeks_mask(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """Blush: a soft patch on each cheekbone."""
    cy, cx = r.nose_y + 0.05, 0.55 * r.ear_x
    d2 = ((np.abs(pos[..., 0]) - cx) / 0.22) ** 2 + ((pos[..., 1] - cy) / 0.16) ** 2
    return np.nan_to_num(np.exp(-d2) * _front(pos, r))


def lids_mask(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """Eye shadow: between the eye line and the brows, over the eyes."""
    cx = 0.3 * r.ear_x + 0.05  # over the eye's centre
    band = _smooth(pos[..., 1] - (r.eye_y + 0.02), 0.03) * _smooth(r.brow_y - 0.05 - pos[..., 1],
                                                                 0.06)
    return np.nan_to_num(band * np.exp(-((np.abs(pos[..., 0]) - cx) / 0.2) ** 2)
                         * _front(pos, r))


def face_mask(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """Face skin between the brows and the chin, in front of the ears (freckles, marks)."""
    y = pos[..., 1]
    return np.nan_to_num(_smooth(r.brow_y + 0.3 - y, 0.1) * _smooth(y - r.menton_y, 0.1)
                         * _front(pos, r))


# ---------------------------------------------------------------------------------------------
# Facial hair strands

#: Strand length (dm) range of each kind of facial hair, and roots per texel of the paint
#: map (:data:`PAINT_SIZE`, about 1.7 mm a texel on the face) at full density. Stubble is a
#: dense field of very short hairs (a fine grain and a shadow at the renders' scale), beards
#: fewer, longer strands that overlap into a directional texture.
STRAND_DM = {"stubble": (0.025, 0.045), "moustache": (0.06, 0.11), "goatee": (0.08, 0.16),
             "beard": (0.07, 0.14), "full": (0.12, 0.24)}
STRAND_ROOTS = {"stubble": 4.0, "moustache": 1.6, "goatee": 1.5, "beard": 1.5, "full": 1.7}
#: Opacity one strand adds per texel it crosses (the strands' sum goes through 1 - exp(-x)):
#: low enough that the coverage grows over several strands (skin shows between them where
#: they thin out), not a flat patch that ends at an edge.
STRAND_OPACITY = {"stubble": 0.3, "moustache": 0.6, "goatee": 0.55, "beard": 0.55, "full": 0.6}
#: Width (paint-map texels, the Gaussian's sigma) over which the density falls off at a
#: region's boundary: about 7 mm, as a beard's thins out on the cheeks and the neck.
FALLOFF_TEXELS = 2.5
#: Growth direction on the face (MakeHuman coords, before the surface's tangent plane takes
#: its part): down, a little backward (under the chin and jaw hair points to the throat) and
#: outward by ``OUTWARD_*`` (a moustache's hairs fan out from the philtrum more).
GROWTH_DOWN, GROWTH_BACK = 1.0, 0.5
OUTWARD_FACE, OUTWARD_MOUSTACHE = 0.3, 0.9
#: The skin's darkening under facial hair at full density (the hair's shadow, the roots
#: showing through): BGR, less blue taken out than red (a cool shadow, as dark stubble is).
HAIR_SHADOW = (0.12, 0.16, 0.18)


@njit(cache=True)
def _draw_strands(pos, roots, growth, length_dm, shade, opacity, cover, tone):
    """Draw one strand per root into ``cover`` and ``tone`` ``(S, S)`` (accumulated).

    A strand starts at ``roots[n]`` (row, col texels) and walks ``length_dm[n]`` dm on the
    surface along ``growth[n]`` ``(3,)`` (MakeHuman coords) mapped to texel space by the local
    Jacobian of ``pos`` (``(S, S, 3)`` surface positions, NaN off the surface), so strands
    follow the face's 3-D flow whatever the UV layout; half-texel steps, each splatted
    bilinearly with weight ``opacity``, tapering to the tip. ``tone`` gets ``shade[n]`` times
    the same weights (a strand's own lightness). Stops where the surface ends.
    """
    S = pos.shape[0]
    for n in range(roots.shape[0]):
        r, c = roots[n, 0], roots[n, 1]
        gx, gy, gz = growth[n, 0], growth[n, 1], growth[n, 2]
        walked = 0.0
        while walked < length_dm[n]:
            ir, ic = int(r + 0.5), int(c + 0.5)
            if ir < 1 or ic < 1 or ir > S - 2 or ic > S - 2:
                break
            # d pos / d col and d pos / d row (central differences).
            a0 = 0.5 * (pos[ir, ic + 1, 0] - pos[ir, ic - 1, 0])
            a1 = 0.5 * (pos[ir, ic + 1, 1] - pos[ir, ic - 1, 1])
            a2 = 0.5 * (pos[ir, ic + 1, 2] - pos[ir, ic - 1, 2])
            b0 = 0.5 * (pos[ir + 1, ic, 0] - pos[ir - 1, ic, 0])
            b1 = 0.5 * (pos[ir + 1, ic, 1] - pos[ir - 1, ic, 1])
            b2 = 0.5 * (pos[ir + 1, ic, 2] - pos[ir - 1, ic, 2])
            aa = a0 * a0 + a1 * a1 + a2 * a2
            bb = b0 * b0 + b1 * b1 + b2 * b2
            ab = a0 * b0 + a1 * b1 + a2 * b2
            det = aa * bb - ab * ab
            if not det > 1e-12:  # NaN (an island's edge) or degenerate
                break
            ag = a0 * gx + a1 * gy + a2 * gz
            bg = b0 * gx + b1 * gy + b2 * gz
            # Least squares: the texel step whose surface step is nearest the growth direction.
            tc = (bb * ag - ab * bg) / det
            tr = (aa * bg - ab * ag) / det
            tl = np.sqrt(tc * tc + tr * tr)
            if tl < 1e-9:
                break
            # Splat at (r, c), tapering from root to tip.
            w = opacity * (1.0 - 0.6 * walked / length_dm[n])
            r0, c0 = int(np.floor(r)), int(np.floor(c))
            fr, fc = r - r0, c - c0
            for dr in range(2):
                for dc in range(2):
                    k = w * (fr if dr else 1.0 - fr) * (fc if dc else 1.0 - fc)
                    cover[r0 + dr, c0 + dc] += k
                    tone[r0 + dr, c0 + dc] += k * shade[n]
            # Half a texel on, and the length of that step on the surface.
            h = 0.5 / tl
            c += h * tc
            r += h * tr
            d0, d1, d2 = tc * a0 + tr * b0, tc * a1 + tr * b1, tc * a2 + tr * b2
            walked += h * np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + 1e-6


def strand_growth(pos: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """Growth direction ``(N, 3)`` at root positions ``(N, 3)``: down, back, and ``outward``
    ``(N,)`` toward the root's side (unit vectors)."""
    side = np.sign(pos[:, 0])
    g = np.stack([outward * side, np.full(len(pos), -GROWTH_DOWN),
                  np.full(len(pos), -GROWTH_BACK)], axis=1)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def facial_hair_layer(pos: np.ndarray, r: FaceRegions, look: Look,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Facial hair of ``look`` over the paint map: ``(opacity, lightness, region)``, each
    ``(S, S)`` float32: the strands' coverage in [0, 1], their lightness (about 1) and the
    soft region they grow in times the density (for the skin's shadow).

    Roots are drawn in the region with a probability falling with its soft mask, so the
    density thins out at the boundary instead of ending at an edge; strands are shorter
    there too. The result is masked to where the kind may grow (below the eyes, in front of
    the ears, off the lips), strands that walk past included.
    """
    kind, dens = look.facial_hair, look.facial_hair_density
    S = pos.shape[0]
    on = np.isfinite(pos[..., 0])
    m = np.zeros((S, S), np.float32)
    m[on] = facial_hair_mask(pos[on], r, kind)
    allowed = np.zeros((S, S), np.float32)
    allowed[on] = _hair_allowed(pos[on], r)
    # The blur is in texture space: kept to where hair may grow (it reaches across seams).
    m = cv2.GaussianBlur(m, (0, 0), FALLOFF_TEXELS) * allowed
    cells = np.flatnonzero(m > 0.02)
    # Poisson roots per texel: density thins toward the boundary with the mask.
    k = rng.poisson(STRAND_ROOTS[kind] * dens * m.ravel()[cells] ** 1.5)
    cells = np.repeat(cells, k)
    roots = np.stack([cells // S, cells % S], axis=1) + rng.random((len(cells), 2)) - 0.5
    root_pos = pos.reshape(-1, 3)[cells]
    outward = np.full(len(cells), OUTWARD_FACE)
    if kind in ("moustache", "goatee", "beard", "full"):
        must = facial_hair_mask(root_pos, r, "moustache")
        outward = outward + (OUTWARD_MOUSTACHE - OUTWARD_FACE) * must
    # Strands a little off the flow each (+-0.25 in the growth vector: about 15 degrees).
    growth = strand_growth(root_pos, outward) + rng.normal(0.0, 0.25, (len(cells), 3))
    lo, hi = STRAND_DM[kind]
    mr = m.ravel()[cells]
    length = rng.uniform(lo, hi, len(cells)) * (0.5 + 0.5 * mr)
    shade = rng.uniform(0.7, 1.3, len(cells))
    cover = np.zeros((S, S), np.float64)
    tone = np.zeros((S, S), np.float64)
    _draw_strands(pos.astype(np.float64), roots, growth,
                  length, shade, STRAND_OPACITY[kind], cover, tone)
    opacity = ((1.0 - np.exp(-cover)) * allowed).astype(np.float32)
    light = np.where(cover > 0, tone / np.maximum(cover, 1e-9), 1.0).astype(np.float32)
    return opacity, light, (m * dens).astype(np.float32)


def _hair_allowed(pos: np.ndarray, r: FaceRegions) -> np.ndarray:
    """Where strands may show (they walk past their region's edge): below the eyes, above the
    neck's middle, in front of the ears, off the lips."""
    y = pos[..., 1]
    band = _smooth(r.eye_y - 0.25 - y, 0.1) * _smooth(y - (r.menton_y - 0.55), 0.08)
    return np.nan_to_num(band * _front(pos, r) * (1.0 - lips_mask(pos, r)))


# ---------------------------------------------------------------------------------------------
# Painting

#: Side (texels) of VERSION 6's painted skin map. The renders sample the 512 maps at mip
#: level 1 or 2 for 128-pixel crops (``render.mip_level``): painting at 256 costs a quarter
#: of 512 and shows the same pixels there.
PAINT_SIZE = 256


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1] ``(size, size)`` with about ``cells`` blobs across."""
    g = rng.random((cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC).clip(0.0, 1.0)


def _mix(img: np.ndarray, color, alpha: np.ndarray) -> np.ndarray:
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    return img * (1.0 - a) + np.asarray(color, np.float32) * a


def paint_skin(skin: np.ndarray, pos: np.ndarray, regions: FaceRegions, look: Look
               ) -> np.ndarray:
    """``skin`` ``(T, T, 4)`` uint8 BGRA with ``look`` painted -> a new ``(S, S, 4)`` uint8 at
    the size of ``pos`` (``skin`` is resized to it first).

    ``pos``: ``(S, S, 3)`` rest position under each texel, NaN off the surface
    (:func:`asgpose.synth.uvmap.surface_positions`). The masks are evaluated on the surface's
    texels only (about a third of the map).
    """
    S = pos.shape[0]
    if skin.shape[0] != S:
        skin = cv2.resize(skin, (S, S), interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(look.noise_seed)
    # Every texel, on the surface or not: the tone must reach the gutters that bilinear
    # lookups and mip levels blend in at the seams (the masks are 0 off the surface).
    img = skin[..., :3].astype(np.float32) * np.asarray(look.skin_gain, np.float32) / 255.0
    on = np.isfinite(pos[..., 0])
    p = pos[on]
    px = img[on]
    if look.freckles > 0 or look.age_marks > 0:
        face = face_mask(p, regions)[:, None]
        if look.freckles > 0:
            dots = rng.random((S, S)).astype(np.float32) > 1.0 - 0.08 * look.freckles
            dots = cv2.GaussianBlur(dots.astype(np.float32), (3, 3), 0.6)[on, None] * 1.8
            px = px * (1.0 - 0.35 * np.clip(dots * face, 0, 1)
                       * np.array([0.9, 0.6, 0.4], np.float32))
        if look.age_marks > 0:
            blobs = np.clip((_noise(rng, S, 40)[on, None] - 0.8) * 5.0, 0.0, 1.0)
            px = px * (1.0 - 0.25 * blobs * look.age_marks * face
                       * np.array([0.9, 0.6, 0.45], np.float32))
    if look.blush > 0:
        px = _mix(px, (0.45, 0.4, 0.85), 0.35 * look.blush * cheeks_mask(p, regions))
    if look.eye_shadow is not None:
        px = _mix(px, look.eye_shadow, 0.45 * lids_mask(p, regions))
    if look.lipstick is not None:
        px = _mix(px, look.lipstick, 0.6 * lips_mask(p, regions))
    if look.facial_hair != "none":
        opacity, light, region = facial_hair_layer(pos, regions, look, rng)
        # The skin's shadow under the hair, then the strands in the hair's colour.
        px = px * (1.0 - region[on, None] * np.asarray(HAIR_SHADOW, np.float32))
        strand = np.asarray(look.facial_hair_color, np.float32) * light[on, None]
        a = opacity[on, None]
        px = px * (1.0 - a) + np.clip(strand, 0.0, 1.0) * a
    if look.clothing is not None:
        cover = cloth_cover(p, look.clothing)
        cl = cover > 0
        noise = np.stack([rng.random((S, S)).astype(np.float32)[on][cl],
                          _noise(rng, S, 12)[on][cl]], axis=-1)
        px[cl] = _mix(px[cl], cloth_color(p[cl], look.clothing, noise), cover[cl])
    img[on] = px
    out = skin.copy()
    out[..., :3] = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


def facial_hair_faces(centroids: np.ndarray, regions: FaceRegions, look: Look) -> np.ndarray:
    """Which skin faces (their rest centroids ``(F, 3)``) facial hair mostly covers -> ``(F,)``
    bool: they get the matt facial-hair material (hair scatters, skin shines)."""
    if look.facial_hair == "none":
        return np.zeros(len(centroids), bool)
    m = facial_hair_mask(centroids, regions, look.facial_hair) * look.facial_hair_density
    return m > 0.35


def recolor_hair(tex: np.ndarray, color: tuple[float, float, float]) -> np.ndarray:
    """A hair or brow map ``(S, S, 4)`` uint8 BGRA retinted to ``color`` (BGR [0, 1]), keeping
    its strands' light and dark (luminance about its mean) and its alpha. -> new array."""
    rgb = np.ascontiguousarray(tex[..., :3])
    alpha = np.ascontiguousarray(tex[..., 3])
    lum = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY)
    opaque = cv2.compare(alpha, 128, cv2.CMP_GE)
    mean = cv2.mean(lum, mask=opaque)[0] if cv2.countNonZero(opaque) else cv2.mean(lum)[0]
    rel = np.arange(256, dtype=np.float32) / max(mean, 1.0)
    # Relative contrast kept, compressed a little for light colours (blond strands do not go
    # to white). A function of the luminance only: one 256-entry table per channel (the
    # per-texel float version cost 14 ms a map).
    lut = np.asarray(color, np.float32) * (0.35 + 0.65 * rel)[:, None]
    lut = np.clip(lut * 255.0 + 0.5, 0, 255).astype(np.uint8)
    res = cv2.merge([*cv2.split(cv2.LUT(cv2.merge([lum, lum, lum]), lut[:, None, :])), alpha])
    res.setflags(write=False)
    return res
