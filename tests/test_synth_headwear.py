"""Engine VERSION 8: headwear on the head (``synth.headwear``) and light matched to the
background (``scene.match_background``)."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose.synth import headwear, scene
from asgpose.synth.headwear import HeadAnchors, Headwear


def _light() -> scene.LightingParams:
    return scene.LightingParams(ambient=np.array([0.3, 0.3, 0.3]),
                                directions=np.array([[0.0, 0.0, -1.0]]),
                                colors=np.array([[0.8, 0.8, 0.8]]), specular=1.0)


class _Forced:
    """A generator stand-in whose uniforms are given (to take a branch on purpose)."""

    def __init__(self, u):
        self.u = np.asarray(u, float)

    def random(self, n):
        return self.u[:n]


def test_sample_headwear_rate_kinds_and_fixed_draws():
    rng = np.random.default_rng(0)
    got = [headwear.sample_headwear(rng) for _ in range(4000)]
    worn = [h for h in got if h is not None]
    assert abs(len(worn) / len(got) - headwear.HEADWEAR_P) < 0.02
    share = {k: sum(h.kind == k for h in worn) / len(worn) for k in headwear.KINDS}
    assert all(abs(share[k] - p) < 0.06 for k, p in zip(headwear.KINDS, headwear.KIND_P,
                                                          strict=True))
    # Whatever is drawn, the stream moves on by the same amount.
    a, b = np.random.default_rng(1), np.random.default_rng(2)
    headwear.sample_headwear(a), headwear.sample_headwear(b)
    a2, b2 = np.random.default_rng(1), np.random.default_rng(2)
    a2.random(17), b2.random(17)
    assert a.random() == a2.random() and b.random() == b2.random()
    assert all(0 <= c <= 1 for h in worn for c in h.color + h.color2)


def test_rim_height_is_the_line_through_front_and_back():
    front, back = (1.4, 7.8), (-0.5, 7.1)
    assert headwear.rim_height(1.4, front, back) == pytest.approx(7.8)
    assert headwear.rim_height(-0.5, front, back) == pytest.approx(7.1)
    assert headwear.rim_height(0.45, front, back) == pytest.approx(7.45)


def _sphere(n: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A unit-radius UV sphere centred at (0, 7.5, 0.4): vertices, normals, faces."""
    th, ph = np.meshgrid(np.linspace(0.05, np.pi - 0.05, n), np.linspace(0, 2 * np.pi, n,
                                                                             endpoint=False))
    d = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], -1).reshape(-1, 3)
    faces = []
    for i in range(n):
        for j in range(n - 1):
            a, b = i * n + j, ((i + 1) % n) * n + j
            faces += [(a, b, b + 1), (a, b + 1, a + 1)]
    return d + np.array([0.0, 7.5, 0.4]), d, np.asarray(faces)


def _anchors() -> HeadAnchors:
    return HeadAnchors(brow_y=7.6, brow_z=1.3, crown_y=8.5, back_z=-0.6,
                       ear_l=np.array([1.0, 7.3, 0.4]), ear_r=np.array([-1.0, 7.3, 0.4]))


def _hw(kind: str) -> Headwear:
    return Headwear(kind=kind, color=(0.1, 0.2, 0.3), color2=(0.9, 0.9, 0.9), stripes=True,
                    rim_front=0.3, rim_back_dm=0.1, thickness_dm=0.1, slouch_dm=0.0,
                    brim_dm=0.7, brim_tilt_deg=10.0)


def test_crown_is_the_skin_above_the_rim_pushed_out():
    v, n, f = _sphere()
    a, hw = _anchors(), _hw("beanie")
    part = headwear.crown(v, n, f, hw, a, seed=0)
    r = np.linalg.norm(part.vertices - np.array([0.0, 7.5, 0.4]), axis=1)
    assert np.allclose(r, 1.1)  # the unit sphere plus the thickness
    assert len(part.faces) and part.faces.max() < len(part.vertices)
    inside = headwear.inside_crown(v, hw, a)
    assert inside.any() and not inside.all()
    # Nothing of the crown comes near the ears.
    for ear in (a.ear_l, a.ear_r):
        assert np.linalg.norm(part.vertices - ear, axis=1).min() > headwear.EAR_CLEAR_DM - 0.11
    assert part.uvs.shape == (len(part.faces), 3, 2) and part.texture.shape[2] == 4


def test_cap_brim_points_forward_and_down_and_headphones_cover_the_ears():
    v, n, f = _sphere()
    a = _anchors()
    crown, brim = headwear.build_parts(v, n, f, np.zeros((0, 3)), _hw("cap"), a, seed=0)
    inner, outer = np.split(brim.vertices, 2)
    mid = len(inner) // 2
    assert outer[mid, 2] - inner[mid, 2] > 0.5  # forward (z) by about the brim's length
    assert outer[mid, 1] < inner[mid, 1]  # tilted down
    (ph,) = headwear.build_parts(v, n, f, np.zeros((0, 3)), _hw("headphones"), a, seed=0)
    # Each cup's outer disc is centred on its ear, beside it; the band clears the head's top.
    for ear, s in ((a.ear_l, 1), (a.ear_r, -1)):
        d = ph.vertices - ear
        beside = (np.linalg.norm(d[:, 1:], axis=1) < 1e-9) & (s * d[:, 0] > 0)
        assert beside.sum() == 1 and s * d[beside, 0][0] > 0.2
    assert ph.vertices[:, 1].max() > v[:, 1].max()
    assert headwear.inside_crown(v, _hw("headphones"), a).sum() == 0


def test_match_background_tints_the_ambient_and_lights_from_the_bright_side():
    bg = np.zeros((64, 64, 3), np.uint8)
    bg[:, 40:] = (0, 0, 255)  # a red right third (BGR)
    out = scene.match_background(_light(), bg, _Forced([0.0, 1.0, 1.0, 0.0]))
    assert out.ambient[2] > out.ambient[0]  # the ambient turned red
    assert len(out.directions) == 2
    d, c = out.directions[-1], out.colors[-1]
    assert d[0] > 0.5 and d[2] > 0  # from the right, behind the head
    assert c[2] > 5 * max(c[0], c[1])  # in the red of that side
    assert np.isclose(np.linalg.norm(d), 1.0)
    # A uniform background: tint only, no light from a side.
    grey = scene.match_background(_light(), np.full((64, 64, 3), 128, np.uint8),
                                  _Forced([0.0, 0.5, 0.5, 0.0]))
    assert len(grey.directions) == 1 and np.allclose(grey.ambient, grey.ambient[0])
    # Not drawn: the studio light as it was.
    light = _light()
    assert scene.match_background(light, bg, _Forced([0.99, 0.5, 0.5, 0.5])) is light
