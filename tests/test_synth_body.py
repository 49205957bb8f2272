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
