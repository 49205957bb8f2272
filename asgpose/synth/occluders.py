"""2D occluders drawn on a rendered crop, placed from the projected face points.

Glasses, sunglasses, face masks, hands and blocks (a phone, a cup, a microphone...). They are
drawn after rendering with OpenCV primitives: cheap, and the pose label is unaffected (the head
under them did not move). Points follow ``asgpose.synth.mesh.AFLW21_NAMES``: ``(21, 2)`` pixels
with NaN where the point is hidden (self-occluded).
"""

from __future__ import annotations

import cv2
import numpy as np

from asgpose.synth.mesh import AFLW21_NAMES

_IDX = {n: i for i, n in enumerate(AFLW21_NAMES)}


def _pt(points: np.ndarray, name: str) -> np.ndarray:
    return np.asarray(points[_IDX[name]], dtype=np.float64)


def _visible(p: np.ndarray) -> bool:
    return bool(np.isfinite(p).all())


def _ipt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _face_scale(points: np.ndarray) -> float:
    """A length in pixels that tracks the face size: the diagonal of the visible-point box."""
    ok = np.isfinite(points).all(axis=1)
    if ok.sum() < 2:
        return 0.0
    p = points[ok]
    return float(np.hypot(*(p.max(0) - p.min(0))))


def _eye(points: np.ndarray, side: str, fallback: dict | None) -> np.ndarray:
    p = _pt(points, f"{side}_eye_center")
    if not _visible(p) and fallback is not None:
        return np.asarray(fallback.get(f"{side}_eye", p), dtype=np.float64)
    return p


def draw_glasses(img: np.ndarray, points: np.ndarray, rng: np.random.Generator,
                 sun: bool = False, mask: np.ndarray | None = None) -> bool:
    """Frames (and dark lenses if ``sun``) around the visible eyes. Returns whether drawn.
    ``mask`` ``(H, W)`` uint8: where given, each primitive is drawn into it too, at its opacity
    (255 opaque), the footprint that :func:`cast_shadow` needs; likewise below."""
    scale = _face_scale(points)
    eyes = [(s, _pt(points, f"{s}_eye_center")) for s in ("right", "left")]
    eyes = [(s, e) for s, e in eyes if _visible(e)]
    if not eyes or scale < 8:
        return False
    rw = scale * rng.uniform(0.11, 0.16)
    rh = rw * rng.uniform(0.6, 0.9)
    if len(eyes) == 2:
        d = eyes[1][1] - eyes[0][1]
        ang = float(np.degrees(np.arctan2(d[1], d[0])))
        rw = min(rw, 0.45 * float(np.hypot(*d)) + 1)  # lenses must not overlap on turned heads
    else:
        ang = float(rng.uniform(-10, 10))
    frame = tuple(float(v) for v in rng.uniform(0, 90 if rng.random() < 0.7 else 230, 3))
    th = max(int(round(scale * rng.uniform(0.008, 0.025))), 1)
    for _, e in eyes:
        c, axes = _ipt(e), (max(int(rw), 1), max(int(rh), 1))
        if sun:
            lens = img.copy()
            cv2.ellipse(lens, c, axes, ang, 0, 360, tuple(float(v) for v in rng.uniform(0, 40, 3)),
                        -1, lineType=cv2.LINE_AA)
            a = float(rng.uniform(0.75, 0.97))
            cv2.addWeighted(lens, a, img, 1 - a, 0, dst=img)
            if mask is not None:
                cv2.ellipse(mask, c, axes, ang, 0, 360, int(round(255 * a)), -1,
                            lineType=cv2.LINE_AA)
        cv2.ellipse(img, c, axes, ang, 0, 360, frame, th, lineType=cv2.LINE_AA)
        if mask is not None:
            cv2.ellipse(mask, c, axes, ang, 0, 360, 255, th, lineType=cv2.LINE_AA)
    if len(eyes) == 2:
        a, b = eyes[0][1], eyes[1][1]
        u = (b - a) / max(float(np.hypot(*(b - a))), 1e-6)
        cv2.line(img, _ipt(a + u * rw), _ipt(b - u * rw), frame, th, lineType=cv2.LINE_AA)
        if mask is not None:
            cv2.line(mask, _ipt(a + u * rw), _ipt(b - u * rw), 255, th, lineType=cv2.LINE_AA)
    for side, e in eyes:  # temple arms toward a visible ear
        ear = _pt(points, f"{side}_ear")
        if _visible(ear):
            u = ear - e
            n = max(float(np.hypot(*u)), 1e-6)
            cv2.line(img, _ipt(e + u / n * rw), _ipt(ear), frame, th, lineType=cv2.LINE_AA)
            if mask is not None:
                cv2.line(mask, _ipt(e + u / n * rw), _ipt(ear), 255, th, lineType=cv2.LINE_AA)
    return True


def draw_mask(img: np.ndarray, points: np.ndarray, rng: np.random.Generator,
              mask: np.ndarray | None = None) -> bool:
    """A surgical / cloth face mask from below the eyes to under the chin."""
    names = ("right_ear", "nose_right", "nose_tip", "nose_left", "left_ear", "mouth_left", "chin",
             "mouth_right")
    pts = {n: _pt(points, n) for n in names}
    chin, nose = pts["chin"], pts["nose_tip"]
    if not (_visible(chin) and _visible(nose)):
        return False
    down = chin - nose
    poly = []
    # Upper edge across the nose bridge, between the visible ears (or the nose wings).
    for n in ("right_ear", "nose_right", "nose_tip", "nose_left", "left_ear"):
        p = pts[n]
        if _visible(p):
            poly.append(p - 0.25 * down if n == "nose_tip" else p - 0.1 * down)
    for n in ("left_ear", "mouth_left", "chin", "mouth_right", "right_ear"):
        p = pts[n]
        if _visible(p):
            k = 0.35 if n == "chin" else 0.6 if n.endswith("ear") else 0.15
            poly.append(p + k * down)
    if len(poly) < 4:
        return False
    poly = np.asarray(poly)
    hull = cv2.convexHull(np.round(poly).astype(np.int32))
    colour = rng.choice([(235, 215, 170), (245, 245, 245), (40, 40, 40), (200, 160, 120)])
    colour = tuple(float(v) * rng.uniform(0.8, 1.05) for v in colour)
    layer = img.copy()
    cv2.fillConvexPoly(layer, hull, colour, lineType=cv2.LINE_AA)
    if mask is not None:
        cv2.fillConvexPoly(mask, hull, 255, lineType=cv2.LINE_AA)
    # Soft vertical shading: masks are lit like the face under them, darker at the bottom.
    ys = hull[:, 0, 1]
    y0, y1 = int(ys.min()), int(ys.max()) + 1
    if y1 > y0:
        m = np.zeros(img.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, hull, 1)
        ramp = np.linspace(1.0, rng.uniform(0.6, 0.9), max(y1 - y0, 1), dtype=np.float32)
        shade = np.ones(img.shape[0], np.float32)
        lo, hi = max(y0, 0), min(y1, img.shape[0])
        if hi > lo:
            shade[lo:hi] = ramp[lo - y0:hi - y0]
        f = np.where(m[..., None] > 0, shade[:, None, None], 1.0)
        layer = np.clip(layer * f, 0, 255).astype(np.uint8)
    img[:] = layer
    return True


def draw_hand(img: np.ndarray, points: np.ndarray, rng: np.random.Generator,
              mask: np.ndarray | None = None) -> bool:
    """A palm with fingers over a random face part, in the skin colour of the rendered face."""
    scale = _face_scale(points)
    ok = np.isfinite(points).all(axis=1)
    if scale < 8 or not ok.any():
        return False
    target = points[ok][int(rng.integers(int(ok.sum())))]
    h, w = img.shape[:2]
    tx, ty = _ipt(target)
    tx, ty = min(max(tx, 0), w - 1), min(max(ty, 0), h - 1)
    skin = img[ty, tx].astype(np.float64) * rng.uniform(0.8, 1.2)
    colour = tuple(float(v) for v in np.clip(skin, 30, 255))
    ang = rng.uniform(0, 2 * np.pi)
    palm = scale * rng.uniform(0.12, 0.2)
    c = target + rng.normal(0, 0.1 * scale, 2) + palm * 1.2 * np.array([np.cos(ang), np.sin(ang)])
    layer = img.copy()
    cv2.ellipse(layer, _ipt(c), (int(palm), int(palm * 1.2)), float(np.degrees(ang)) + 90, 0, 360,
                colour, -1, lineType=cv2.LINE_AA)
    if mask is not None:
        cv2.ellipse(mask, _ipt(c), (int(palm), int(palm * 1.2)), float(np.degrees(ang)) + 90, 0,
                    360, 255, -1, lineType=cv2.LINE_AA)
    fdir = -np.array([np.cos(ang), np.sin(ang)])
    side = np.array([-fdir[1], fdir[0]])
    fw = max(int(palm * 0.35), 1)
    for k in range(4):
        base = c + fdir * palm * 0.8 + side * (k - 1.5) * palm * 0.5
        tip = base + fdir * palm * rng.uniform(0.9, 1.5)
        cv2.line(layer, _ipt(base), _ipt(tip), colour, fw, lineType=cv2.LINE_AA)
        if mask is not None:
            cv2.line(mask, _ipt(base), _ipt(tip), 255, fw, lineType=cv2.LINE_AA)
    layer = cv2.GaussianBlur(layer, (3, 3), 0)
    img[:] = layer
    return True


def draw_block(img: np.ndarray, points: np.ndarray, rng: np.random.Generator,
               texture: np.ndarray | None = None, mask: np.ndarray | None = None) -> bool:
    """A rectangle or rotated box (phone, cup, microphone...) over part of the face."""
    scale = _face_scale(points)
    ok = np.isfinite(points).all(axis=1)
    if scale < 8 or not ok.any():
        return False
    p = points[ok]
    centre = p.mean(0) + rng.normal(0, 0.35, 2) * (p.max(0) - p.min(0) + 1)
    size = scale * rng.uniform(0.15, 0.45, 2)
    box = cv2.boxPoints(((float(centre[0]), float(centre[1])), (float(size[0]), float(size[1])),
                         float(rng.uniform(0, 180))))
    poly = np.round(box).astype(np.int32)
    if mask is not None:
        cv2.fillConvexPoly(mask, poly, 255)
    if texture is not None:
        m = np.zeros(img.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, poly, 1)
        img[m > 0] = texture[m > 0]
    else:
        colour = tuple(float(v) for v in rng.uniform(0, 255, 3))
        cv2.fillConvexPoly(img, poly, colour, lineType=cv2.LINE_AA)
    return True


OCCLUDERS = ("glasses", "sunglasses", "mask", "hand", "block")
_OCCLUDER_P = np.array([0.3, 0.15, 0.2, 0.2, 0.15])


def random_occluder(img: np.ndarray, points: np.ndarray, rng: np.random.Generator,
                    p: float = 0.3, texture: np.ndarray | None = None,
                    mask: np.ndarray | None = None) -> str:
    """With probability ``p`` draw one occluder in place. Returns its name or ``""``.
    ``mask`` ``(H, W)`` uint8: receives the occluder's footprint (the draws are the same)."""
    if rng.random() >= p:
        return ""
    name = OCCLUDERS[int(rng.choice(len(OCCLUDERS), p=_OCCLUDER_P))]
    if name == "glasses":
        done = draw_glasses(img, points, rng, mask=mask)
    elif name == "sunglasses":
        done = draw_glasses(img, points, rng, sun=True, mask=mask)
    elif name == "mask":
        done = draw_mask(img, points, rng, mask=mask)
    elif name == "hand":
        done = draw_hand(img, points, rng, mask=mask)
    else:
        done = draw_block(img, points, rng, texture=texture, mask=mask)
    return name if done else ""


#: How far behind each occluder the face lies (metres, uniform range): the shadow's offset
#: and blur grow with it. Glasses sit ~1.5 cm in front of the face, a mask lies on it, a hand or
#: a held object is a few centimetres off.
SHADOW_GAP_M = {"glasses": (0.01, 0.02), "sunglasses": (0.01, 0.02), "mask": (0.002, 0.006),
                "hand": (0.015, 0.05), "block": (0.02, 0.08)}
#: Lights that reach the face from less than this far in front (|z| of the unit direction)
#: throw the occluder's shadow off the visible face: none is drawn.
MIN_FRONT = 0.2


def key_light_share(ambient: np.ndarray, colors: np.ndarray) -> float:
    """The share of a face's light that the key light (the first of ``colors`` ``(L, 3)``)
    gives, with ``ambient`` ``(3,)``: what the key light's shadow takes away. A typical
    surface sees the key light at n.l ~ 0.7 and the others at ~0.5."""
    cols = np.atleast_2d(np.asarray(colors, np.float64))
    if len(cols) == 0:
        return 0.0
    key = 0.7 * float(cols[0].mean())
    rest = float(np.asarray(ambient, np.float64).mean()) + 0.5 * float(cols[1:].mean(1).sum())
    return key / max(key + rest, 1e-9)


def cast_shadow(image: np.ndarray, footprint: np.ndarray, coverage: np.ndarray,
                light_dir: np.ndarray, px_per_m: float, gap_m: float, share: float
                ) -> np.ndarray:
    """The shadow of a 2-D occluder on the face under it: ``image`` ``(H, W, 3)`` uint8, with
    the occluder drawn, darkened where the key light, from ``light_dir`` ``(3,)`` (camera
    frame, toward the light), is blocked.

    The occluder's ``footprint`` ``(H, W)`` (its opacity in [0, 1],
    :func:`random_occluder`'s ``mask`` / 255) is moved to where its shadow lands on a surface
    ``gap_m`` behind it, ``gap_m * light_xy / light_z`` metres at ``px_per_m``, blurred by a
    penumbra that grows with the gap (sigma a quarter of it), and darkens by ``share`` (the key
    light's part of the light, :func:`key_light_share`) what the renderer covered
    (``coverage`` ``(H, W)`` in [0, 1]: the head and body, not the far background) and the
    occluder does not hide. Returns a new image; ``image`` itself when the light is not in
    front of the face or there is no footprint.
    """
    d = np.asarray(light_dir, np.float64)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    foot = np.clip(np.asarray(footprint, np.float32), 0.0, 1.0)
    if d[2] > -MIN_FRONT or share <= 0.0 or not foot.any():
        return image
    shift = gap_m * px_per_m * d[:2] / d[2]  # lz < 0: away from the light's side
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    h, w = foot.shape
    shadow = cv2.warpAffine(foot, M, (w, h), flags=cv2.INTER_LINEAR, borderValue=0.0)
    shadow = cv2.GaussianBlur(shadow, (0, 0), max(0.5, 0.25 * gap_m * px_per_m))
    dark = share * shadow * np.clip(coverage, 0.0, 1.0) * (1.0 - foot)
    out = image.astype(np.float32) * (1.0 - dark[..., None])
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
