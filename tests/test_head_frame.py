"""The head frame of the labels (engine VERSION 5): the canonical face fit, its sign, its table.

The fit itself needs the data pack (MakeHuman assets and MediaPipe's canonical model): those
tests skip cleanly without it; the geometry tests run anywhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from asgpose import geometry
from asgpose.synth import head_frame as hf
from tests.conftest import shared_path


def _rotation(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """Head-frame (camera axes) rotation of a head at pose (pitch, yaw, roll)."""
    return geometry.to_camera_orientation(geometry.euler_deg_to_matrix([pitch, yaw, roll]))


def test_fit_similarity_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    R = _rotation(12.0, -30.0, 5.0)
    dst = 0.7 * src @ R.T + np.array([0.1, -0.2, 0.3])
    fit = hf.fit_similarity(src, dst, rng.uniform(0.1, 1.0, 50))
    assert fit.scale == pytest.approx(0.7) and np.allclose(fit.R, R)
    assert np.allclose(fit.apply(src), dst)
    # A mirrored target is not a pose: the fit stays a proper rotation.
    mirrored = hf.fit_similarity(src, src * [-1, 1, 1])
    assert np.linalg.det(mirrored.R) == pytest.approx(1.0)


def test_closest_points_on_triangles_match_a_dense_search():
    rng = np.random.default_rng(1)
    a, b, c = rng.normal(size=(3, 300, 3))
    p = 2.0 * rng.normal(size=(300, 3))
    q = hf.closest_points_on_triangles(p, a, b, c)
    n = 60
    u, v = np.meshgrid(np.arange(n + 1) / n, np.arange(n + 1) / n, indexing="ij")
    keep = u + v <= 1.0 + 1e-12
    u, v = u[keep], v[keep]
    grid = a[:, None] + (b - a)[:, None] * u[None, :, None] + (c - a)[:, None] * v[None, :, None]
    best = np.linalg.norm(grid - p[:, None], axis=2).min(axis=1)
    got = np.linalg.norm(q - p, axis=1)
    assert (got <= best + 1e-12).all()  # never farther than any grid point
    assert (best - got).max() < 0.05  # and on the triangle (the grid is 1/60 of an edge)


def test_icp_recovers_a_known_pose_with_the_project_sign():
    """Lay a face onto a copy of itself turned by a known pose: the fit reports that pose.
    Pitch +8 is a head that looks up (its nose rises in the camera frame), as in
    docs/CONVENTIONS.md."""
    from asgpose.synth.mesh import procedural_head

    head = procedural_head(0, n_lat=32, n_lon=48)
    v = head.vertices[:-1].astype(np.float64)  # the extra head-centre vertex has no face
    face = head.faces[v[head.faces].mean(axis=1)[:, 2] < -0.02]  # the front of the head
    src = v[np.unique(face)]
    for pose in ((8.0, 0.0, 0.0), (-6.0, 10.0, 3.0)):
        Q = _rotation(*pose)
        target = hf.TriangleSurface(0.9 * v @ Q.T + [0.0, 0.01, 0.0], face)
        fit, rms = hf.icp_similarity(src, target, hf.Similarity(1.0, np.eye(3), np.zeros(3)))
        assert rms < 1e-4
        assert hf.pose_in_canonical_deg(fit.R) == pytest.approx(pose, abs=0.05)
        assert fit.scale == pytest.approx(0.9, abs=1e-3)
    nose = v[head.landmarks["nose_tip"]]
    assert (_rotation(8.0, 0.0, 0.0) @ nose)[1] < nose[1]  # y down: + pitch raises the nose


# ---------------------------------------------------------------------------------------------
# On the data pack


@pytest.fixture(scope="module")
def pack():
    from asgpose.synth.makehuman import HeadRecipe, load_assets

    assets = load_assets(str(shared_path("assets", "makehuman")))
    canonical = hf.read_canonical_face(
        shared_path("peers", "mediapipe", "canonical_face_model.obj"))
    bare = {"skin": assets.skins[0], "hair": "none", "eyebrows": None, "eye_color": None,
            "neck": "fade"}
    axes = HeadRecipe(canonical_frame=False)  # MakeHuman's own axes: what the fit measures

    def fit(weights: dict[str, float], init: hf.Similarity | None = None) -> hf.Similarity:
        inst = assets.build(weights, bare, recipe=axes)
        skin = inst.faces[np.isin(inst.face_material, [0, 2, 5])]
        surf = hf.face_surface(inst.vertices, skin, assets.named_vertex("menton"))
        if init is not None:
            return hf.icp_similarity(canonical, surf, init, hf.canonical_weights(canonical))[0]
        v = inst.vertices.astype(np.float64)
        named = np.array([v[assets.named_vertex(m)] for _, _, m in hf.NAMED_CORRESPONDENCES])
        return hf.fit_canonical_face(canonical, named, surf)[1]

    return assets, canonical, fit


def test_named_pairs_are_the_points_they_name(pack):
    assets, canonical, _ = pack
    c = {name: canonical[i] for name, i, _ in hf.NAMED_CORRESPONDENCES}
    assert c["right eye, outer corner"][0] < c["right eye, inner corner"][0] < 0
    assert 0 < c["left eye, inner corner"][0] < c["left eye, outer corner"][0]
    assert canonical[:, 2].argmin() == 4 and canonical[:, 1].argmax() == 152  # z back, y down
    for name, _, mh_name in hf.NAMED_CORRESPONDENCES:
        assert mh_name in assets.base_landmarks["named"], name


def test_canonical_fit_of_the_base_mesh(pack):
    """MakeHuman's upright base head looks 1.5 deg down in the canonical frame (MediaPipe's
    weights; 1.05 with uniform weights); the named pairs alone say something else, and the
    table reproduces the fit of the base and of the reference head."""
    from asgpose.synth.makehuman import DEFAULT_HUMAN, macro_weights

    assets, canonical, fit = pack
    dense = fit({})
    pitch, yaw, roll = hf.pose_in_canonical_deg(dense.R)
    assert pitch == pytest.approx(-1.48, abs=0.15)
    assert abs(yaw) < 0.1 and abs(roll) < 0.1  # a symmetric face on a symmetric head
    assert 0.85 < dense.scale < 0.95  # scale free: the canonical face is larger
    ref = fit(macro_weights(**DEFAULT_HUMAN))
    assert hf.pose_in_canonical_deg(ref.R) == pytest.approx(hf.REFERENCE_POSE_DEG, abs=0.1)
    assert hf.pose_in_canonical_deg(hf.canonical_fit_rotation({})) == pytest.approx(
        [pitch, yaw, roll], abs=0.3)
    # The canonical face laid on itself, turned by a known pose, gives that pose back.
    from asgpose.synth.mh_formats import read_obj

    faces = read_obj(shared_path("peers", "mediapipe", "canonical_face_model.obj")).faces
    for pose in ((5.0, 0.0, 0.0), (-4.0, 8.0, -3.0)):
        surf = hf.TriangleSurface(canonical @ _rotation(*pose).T, faces)
        got, rms = hf.icp_similarity(canonical, surf, hf.Similarity(1.0, np.eye(3),
                                                                     np.zeros(3)))
        assert rms < 1e-5 and hf.pose_in_canonical_deg(got.R) == pytest.approx(pose, abs=0.05)


@pytest.mark.slow
def test_table_follows_the_identities_own_fits(pack):
    """Identities turn the fit (1.9 deg std of pitch over val identities); the table's first
    order follows their own dense fits to 0.4 deg RMS (experiments/head_frame_fit.py)."""
    from asgpose.synth import engine
    from asgpose.synth.makehuman import DEFAULT_HUMAN, macro_weights

    assets, _, fit = pack
    ref = fit(macro_weights(**DEFAULT_HUMAN))
    for i in (0, 1, 2):
        rng = np.random.Generator(np.random.PCG64(engine.identity_seed_sequence(0, i, "val")))
        w, _ = assets.sample_weights(rng)
        w = {k: v for k, v in w.items() if not k.startswith("expression/")}
        own = hf.pose_in_canonical_deg(fit(w, ref).R)
        table = hf.pose_in_canonical_deg(hf.canonical_fit_rotation(w))
        assert table == pytest.approx(own, abs=1.5), i


def test_version5_heads_are_the_version4_heads_in_the_canonical_frame(pack):
    from asgpose.synth.makehuman import RECIPES, HeadRecipe

    assets, _, _ = pack
    w, _ = assets.sample_weights(np.random.default_rng(5))
    meta = {"skin": assets.skins[0], "hair": "short02", "eyebrows": assets.eyebrows[0],
            "eye_color": "brown_eye", "neck": "fade"}
    v4 = assets.build(w, meta, recipe=RECIPES["4"])
    v5 = assets.build(w, meta, recipe=HeadRecipe(bias={}))
    M = hf.canonical_from_makehuman(w)
    assert np.allclose(v5.vertices, v4.vertices.astype(np.float64) @ M.T, atol=2e-6)
    # The frame ignores the expression targets.
    expr = {k: v for k, v in w.items() if not k.startswith("expression/")}
    assert np.allclose(hf.canonical_from_makehuman(expr), M)
    assert v5.landmarks["chin"] == assets.named_vertex("menton")
    assert v4.landmarks["chin"] == assets.named_vertex("chin")
