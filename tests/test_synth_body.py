"""Engine VERSION 6: the upper body (attached, turning apart from the head without moving the
head's label), clothing, and the facial variety painted on the skin (beards only on the lower
face)."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose import geometry
from asgpose.synth import appearance, body, clothing, engine
from asgpose.synth.camera import perspective_camera
from asgpose.synth.render import face_points_2d, place_head, posed_vertices, render_head

CAM = perspective_camera(256, 256, 40.0)


@pytest.fixture(scope="module")
def assets(makehuman_dir):
    from asgpose.synth.makehuman import load_assets

    return load_assets(str(makehuman_dir))


@pytest.fixture(scope="module")
def v6(assets):
    from asgpose.synth.makehuman import RECIPES

    rng = np.random.default_rng(5)
    return assets.sample(rng, recipe=RECIPES["6"])


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def test_torso_is_attached_to_the_neck(assets):
    """One skin from the head to the chest: its only cuts are the torso's and the arms' (no
    boundary between the neck and the torso), and the neck's lowest ring is torso."""
    from asgpose.synth.makehuman import _boundary_edges

    faces, uvs = assets.body_skin()
    cut, _ = _boundary_edges(faces, uvs)
    y = assets.coord[np.unique(cut), 1]
    assert y.max() < body.NECK_BASE_Y - 1.0  # every cut far below the neck
    # The head-only mesh's cut (VERSION 5's neck) is inside the upper body's skin.
    head_cut, _ = _boundary_edges(assets.faces[assets.face_kind == 0],
                                  assets.uvs[assets.face_kind == 0])
    assert np.isin(np.unique(head_cut), faces).all()
    assert not np.isin(np.unique(head_cut), np.unique(cut)).any()


def test_neck_weights_one_on_the_face_zero_on_the_torso(assets, v6):
    w = v6.neck_weight
    assert w.shape == (len(v6.vertices),) and w.min() == 0.0 and w.max() == 1.0
    assert np.all(w[v6.face_points] == 1.0)
    assert w[v6.landmarks["head_center"]] == 1.0
    torso = np.arange(assets.n_render_verts, assets.n_body_verts)
    assert np.median(w[torso]) == 0.0
    assert body.neck_weights(np.array([7.0, 6.2, 5.95, 5.7, 4.0]), 6.2).tolist()[::4] == [1, 0]


@pytest.mark.parametrize("turn", [(0.0, 70.0, 0.0), (40.0, -50.0, 15.0), (-40.0, 0.0, -20.0)])
def test_torso_turn_keeps_the_head_and_its_label(v6, turn):
    """The head (weight 1) is posed by Q exactly whatever the torso does; the label and the face
    points are the head's; the torso follows B about the pivot; the neck does not tear."""
    R = geometry.euler_deg_to_matrix([5.0, 20.0, -3.0])
    Q, t = place_head(v6, R, CAM, np.array([0.0, 0.0, 0.9]), "apparent")
    B = body.torso_orientation(Q, np.asarray(turn))
    X = posed_vertices(v6, v6.vertices, Q, B)
    rigid = posed_vertices(v6, v6.vertices, Q)
    head = v6.neck_weight == 1.0
    np.testing.assert_array_equal(X[head], rigid[head])
    torso = v6.neck_weight == 0.0
    p = v6.neck_pivot
    np.testing.assert_allclose(X[torso], (v6.vertices[torso] - p) @ B.T + Q @ p, atol=1e-9)
    # No tearing: an edge stretches by at most the turn of its weight difference at its
    # distance from the pivot (a twist shears the neck's skin, continuously); most do not.
    e = _edges(v6.faces[np.isin(v6.face_material, [0, 6, 7])])
    rest = np.linalg.norm(v6.vertices[e[:, 0]] - v6.vertices[e[:, 1]], axis=1)
    posed = np.linalg.norm(X[e[:, 0]] - X[e[:, 1]], axis=1)
    theta = np.radians(geometry.geodesic_deg(np.eye(3), B.T @ Q))
    dw = np.abs(np.diff(v6.neck_weight[e], axis=1)).ravel()
    radius = np.linalg.norm(v6.vertices[e] - p, axis=2).max(axis=1)
    assert np.all(posed <= rest + theta * dw * radius + 1e-6)
    assert np.percentile(posed / np.maximum(rest, 1e-9), 95) < 1.2
    still = render_head(v6, R, CAM, size=96, t=t, pose_frame="apparent")
    turned = render_head(v6, R, CAM, size=96, t=t, pose_frame="apparent", body=B)
    np.testing.assert_array_equal(turned.R, still.R)
    a, b = face_points_2d(v6, Q, t, CAM), face_points_2d(v6, Q, t, CAM, B)
    both = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    np.testing.assert_allclose(a[both], b[both], atol=1e-9)
    assert not np.array_equal(turned.image, still.image)


def test_torso_turn_within_the_necks_range():
    rng = np.random.default_rng(0)
    turns = np.array([body.sample_torso_turn(rng) for _ in range(2000)])
    limits = [body.REL_PITCH_MAX, body.REL_YAW_MAX, body.REL_ROLL_MAX]
    assert np.all(np.abs(turns) < limits)
    assert 15.0 < np.median(np.abs(turns[:, 1])) < 40.0  # moderate turns are the common ones
    assert np.abs(turns[:, 1]).max() > 60.0


def test_beards_only_on_the_lower_face(assets):
    """Painting every kind of facial hair changes texels only below the eyes, above the upper
    neck and in front of the ears."""
    pos, r = assets.surface_map(), assets.face_regions
    skin = np.full((assets.texture_size, assets.texture_size, 4), 170, np.uint8)
    plain = appearance.paint_skin(skin, pos, r, appearance.Look())
    for kind in appearance.FACIAL_HAIR[1:]:
        look = appearance.Look(facial_hair=kind, facial_hair_density=0.9, noise_seed=3)
        changed = np.any(appearance.paint_skin(skin, pos, r, look) != plain, axis=-1)
        assert changed.sum() > 200, kind
        p = pos[changed]
        assert np.isfinite(p).all()
        assert p[:, 1].max() < r.eye_y and p[:, 1].min() > r.menton_y - 0.6, kind
        assert p[:, 2].min() > r.ear_z, kind
    m = appearance.facial_hair_mask(pos, r, "moustache")
    assert np.nanmax(pos[..., 1][m > 0.5]) < r.subnasale_y
    assert np.nanmin(pos[..., 1][m > 0.5]) > r.mouth_y


def test_clothing_covers_the_torso_not_the_face():
    chest, chin, nape = [0.0, 4.6, 1.2], [0.0, 6.3, 1.3], [0.0, 5.7, -0.4]
    pts = np.array([chest, chin, nape])
    for neck in clothing.NECKLINES:
        c = clothing.Clothing(neck, (0.1, 0.2, 0.3), (0.9, 0.9, 0.9), "solid", 0.3, 0.0)
        cover = clothing.cloth_cover(pts, c)
        assert cover[1] == 0.0, neck  # the chin is never clothed
        if neck == "bare":
            assert not cover.any()
        elif neck not in ("vneck", "scoop"):
            assert cover[0] == 1.0 and cover[2] == 1.0, neck


def test_version6_draws_what_version5_draws(makehuman_dir):
    """Same identity draws (restyled), same pose, camera, framing; another image."""
    a = engine.render_sample(40, 0, 48, heads=engine.HeadSource(str(makehuman_dir), version="5"))
    b = engine.render_sample(40, 0, 48, heads=engine.HeadSource(str(makehuman_dir), version="6"))
    assert np.array_equal(a.R, b.R) and a.meta["framing"] == b.meta["framing"]
    assert a.meta["head"] == b.meta["head"]
    assert not np.array_equal(a.image, b.image)
    h5 = engine.HeadSource(str(makehuman_dir), version="5").get(0, 1)
    h6 = engine.HeadSource(str(makehuman_dir), version="6").get(0, 1)
    assert h5.meta["weights"] == h6.meta["weights"] and "look" in h6.meta
    # The procedural head has no body: VERSION 6 renders it as every version does.
    p5 = engine.render_sample(3, 0, 32, heads=engine.HeadSource(None, version="5"))
    p6 = engine.render_sample(3, 0, 32, heads=engine.HeadSource(None, version="6"))
    assert np.array_equal(p5.image, p6.image)


def _rot(k: np.ndarray, phi: float) -> np.ndarray:
    """Rotation by ``phi`` about unit axis ``k`` (Rodrigues' formula, written out)."""
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(phi) * K + (1.0 - np.cos(phi)) * K @ K


@pytest.mark.parametrize("theta", [np.radians(50.0), 1e-7])
def test_articulate_turns_each_vertex_by_its_weight(theta):
    """Known answer: with ``B = Q Rot(k, theta)^T``, vertex i goes to
    ``B Rot(k, w_i theta) (X_i - p) + Q p``; weight 1 to ``X Q^T`` bit for bit. A tiny turn
    takes the same formula (no threshold: the neck is continuous in the turn)."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(7, 3))
    w = np.array([0.0, 0.1, 0.25, 0.5, 0.9, 1.0, 1.0])
    p = np.array([0.0, 0.3, -0.1])
    Q = geometry.euler_deg_to_matrix([10.0, -30.0, 5.0])
    k = np.array([0.3, -0.8, 0.2]) / np.linalg.norm([0.3, -0.8, 0.2])
    B = Q @ _rot(k, theta).T
    want = np.array([B @ _rot(k, wi * theta) @ (x - p) + Q @ p for x, wi in zip(X, w, strict=True)])
    got = body.articulate(X, w, Q, B, p)
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_array_equal(got[w == 1.0], (X @ Q.T)[w == 1.0])
    axis, angle = body.axis_angle(_rot(k, theta))
    np.testing.assert_allclose(axis * angle, k * theta, rtol=1e-6, atol=1e-15)


def test_strands_walk_the_surface_flow():
    """On a flat map whose rows run down the surface (y = -row / 100 dm), a strand growing
    down covers the texels straight below its root, for its length, and nothing above."""
    S = 32
    r, c = np.mgrid[0:S, 0:S].astype(np.float64)
    pos = np.stack([c / 100.0, -r / 100.0, np.zeros_like(r)], axis=-1)
    cover, tone = np.zeros((S, S)), np.zeros((S, S))
    appearance._draw_strands(pos, np.array([[10.0, 12.0]]), np.array([[0.0, -1.0, 0.0]]),
                             np.array([0.05]), np.array([1.0]), 1.0, cover, tone)
    rows, cols = np.nonzero(cover > 1e-9)
    assert set(cols) == {12} and rows.min() == 10 and rows.max() == 15  # 5 texels = 0.05 dm
    np.testing.assert_allclose(tone, cover)
    # A growth direction off the surface's plane takes its tangent part: down again.
    again = np.zeros((S, S))
    appearance._draw_strands(pos, np.array([[10.0, 12.0]]), np.array([[0.0, -1.0, 5.0]]),
                             np.array([0.05]), np.array([1.0]), 1.0, again, tone)
    np.testing.assert_allclose(again, cover)


def test_facial_hair_is_matt_and_hair_coloured(assets):
    """A bearded identity: its beard's faces take the matt skin material; the painted texels
    move toward the beard's colour (a dark brown here) from the bare skin's."""
    from asgpose.synth.makehuman import BEARD_SPECULAR, RECIPES

    rng = np.random.default_rng(1)
    weights, meta = assets.sample_weights(rng, bias=RECIPES["6"].bias)
    meta.update(skin=assets.skins[0], hair="none", eyebrows=None, eye_color=None, neck="fade")
    look = appearance.Look(facial_hair="full", facial_hair_density=0.9, noise_seed=4,
                           facial_hair_color=(0.05, 0.08, 0.12))
    bare = assets.build(weights, {**meta, "look": appearance.Look()}, recipe=RECIPES["6"])
    inst = assets.build(weights, {**meta, "look": look}, recipe=RECIPES["6"])
    beard = inst.face_material == 8
    assert beard.sum() > 100 and not (bare.face_material == 8).any()
    assert inst.materials[8].kind == "skin"
    assert inst.materials[8].specular == pytest.approx(BEARD_SPECULAR
                                                       * inst.materials[0].specular)
    pos = assets.surface_map()
    m = appearance.facial_hair_mask(pos, assets.face_regions, "full") > 0.9
    a = bare.materials[0].texture[m][:, :3].astype(float)
    b = inst.materials[0].texture[m][:, :3].astype(float)
    assert b.mean() < 0.6 * a.mean()
    # Darker in the red channel than the blue, as the brown colour (BGR) is and the skin is not.
    assert (b[:, 2] - b[:, 0]).mean() < (a[:, 2] - a[:, 0]).mean()


def test_shared_textures_are_packed_once_and_small_maps_are_their_own_mip():
    """Packing resizes each distinct texture once per level (copies for the materials that
    share it), and a 256 map in a 512 stack is its own level 1, not a resize of its
    upsampled copy."""
    import cv2

    from asgpose.synth.mesh import Material, procedural_head

    inst = procedural_head(0, texture_size=64)
    rng = np.random.default_rng(0)
    big = rng.integers(0, 256, (128, 128, 4), dtype=np.uint8)
    small = inst.materials[0].texture
    inst.materials = [Material(small), Material(big), Material(small, specular=0.0)]
    inst.invalidate()
    lv0, lv1 = inst.packed(0)["textures"], inst.packed(1)["textures"]
    np.testing.assert_array_equal(lv0[0], lv0[2])
    np.testing.assert_array_equal(lv0[0], cv2.resize(small, (128, 128),
                                                     interpolation=cv2.INTER_LINEAR))
    np.testing.assert_array_equal(lv1[0], small)
    np.testing.assert_array_equal(lv1[2], small)
    np.testing.assert_array_equal(lv1[1], cv2.resize(big, (64, 64),
                                                     interpolation=cv2.INTER_AREA))


def test_recolor_hair_keeps_the_strands_relative_lightness():
    """Known answer: each texel becomes ``colour * (0.35 + 0.65 lum / mean_lum)`` (the mean
    over the opaque texels), alpha untouched."""
    import cv2

    tex = np.zeros((4, 4, 4), np.uint8)
    tex[..., :3] = np.array([40, 80, 120, 160], np.uint8)[:, None, None]
    tex[..., 3] = 255
    tex[3, :, 3] = 0  # transparent: left out of the mean
    lum = cv2.cvtColor(np.ascontiguousarray(tex[..., :3]), cv2.COLOR_BGR2GRAY).astype(float)
    mean = lum[:3].mean()
    out = appearance.recolor_hair(tex, (0.2, 0.4, 0.6))
    want = np.array([0.2, 0.4, 0.6]) * (0.35 + 0.65 * lum / mean)[..., None]
    np.testing.assert_allclose(out[..., :3], np.clip(want * 255, 0, 255), atol=0.51)
    np.testing.assert_array_equal(out[..., 3], tex[..., 3])
