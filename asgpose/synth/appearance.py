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
# Painting


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1] ``(size, size)`` with about ``cells`` blobs across."""
    g = rng.random((cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC).clip(0.0, 1.0)


def _mix(img: np.ndarray, color, alpha: np.ndarray) -> np.ndarray:
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    return img * (1.0 - a) + np.asarray(color, np.float32) * a


def paint_skin(skin: np.ndarray, pos: np.ndarray, regions: FaceRegions, look: Look
               ) -> np.ndarray:
    """``skin`` ``(S, S, 4)`` uint8 BGRA with ``look`` painted -> a new ``(S, S, 4)`` uint8.

    ``pos``: ``(S, S, 3)`` rest position under each texel, NaN off the surface
    (:func:`asgpose.synth.uvmap.surface_positions` at the same S).
    """
    S = skin.shape[0]
    rng = np.random.default_rng(look.noise_seed)
    img = skin[..., :3].astype(np.float32) / 255.0
    img = np.clip(img * np.asarray(look.skin_gain, np.float32), 0.0, 1.0)
    if look.freckles > 0 or look.age_marks > 0:
        face = face_mask(pos, regions)
        if look.freckles > 0:
            dots = rng.random((S, S)).astype(np.float32) > 1.0 - 0.08 * look.freckles
            dots = cv2.GaussianBlur(dots.astype(np.float32), (3, 3), 0.6) * 1.8
            img = img * (1.0 - 0.35 * np.clip(dots * face, 0, 1)[..., None]
                         * np.array([0.9, 0.6, 0.4], np.float32))
        if look.age_marks > 0:
            blobs = np.clip((_noise(rng, S, 40) - 0.8) * 5.0, 0.0, 1.0) * look.age_marks
            img = img * (1.0 - 0.25 * (blobs * face)[..., None]
                         * np.array([0.9, 0.6, 0.45], np.float32))
    if look.blush > 0:
        img = _mix(img, (0.45, 0.4, 0.85), 0.35 * look.blush * cheeks_mask(pos, regions))
    if look.eye_shadow is not None:
        img = _mix(img, look.eye_shadow, 0.45 * lids_mask(pos, regions))
    if look.lipstick is not None:
        img = _mix(img, look.lipstick, 0.6 * lips_mask(pos, regions))
    if look.facial_hair != "none":
        m = facial_hair_mask(pos, regions, look.facial_hair)
        strands = rng.random((S, S)).astype(np.float32)
        if look.facial_hair == "stubble":
            # Short hairs: sparse dark dots and a faint shadow over the whole region.
            cover = m * (0.25 + 0.55 * (strands > 0.55)) * look.facial_hair_density
        else:
            # Strands: streaks of varying density, dense in the middle of the region.
            streak = cv2.GaussianBlur(strands, (1, 5), 1.2)
            patch = _noise(rng, S, 24)
            cover = m * np.clip(0.55 + 0.9 * (streak - 0.5) + 0.5 * (patch - 0.5), 0, 1)
            cover = np.clip(cover * (0.6 + 0.6 * look.facial_hair_density), 0.0, 1.0)
        img = _mix(img, look.facial_hair_color, cover)
    if look.clothing is not None:
        noise = np.stack([rng.random((S, S)).astype(np.float32), _noise(rng, S, 12)], axis=-1)
        cover = cloth_cover(pos, look.clothing)
        img = _mix(img, cloth_color(pos, look.clothing, noise), cover)
    # Every texel, on the surface or not: the tone must reach the gutters that bilinear
    # lookups and mip levels blend in at the seams (the masks are 0 off the surface).
    out = skin.copy()
    out[..., :3] = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


def recolor_hair(tex: np.ndarray, color: tuple[float, float, float]) -> np.ndarray:
    """A hair or brow map ``(S, S, 4)`` uint8 BGRA retinted to ``color`` (BGR [0, 1]), keeping
    its strands' light and dark (luminance about its mean) and its alpha. -> new array."""
    lum = cv2.cvtColor(np.ascontiguousarray(tex[..., :3]), cv2.COLOR_BGR2GRAY).astype(np.float32)
    opaque = tex[..., 3] >= 128
    mean = float(lum[opaque].mean()) if opaque.any() else float(lum.mean())
    rel = lum / max(mean, 1.0)
    # Relative contrast kept, compressed a little for light colours (blond strands do not go
    # to white).
    out = np.asarray(color, np.float32) * (0.35 + 0.65 * rel)[..., None]
    res = tex.copy()
    res[..., :3] = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    res.setflags(write=False)
    return res
