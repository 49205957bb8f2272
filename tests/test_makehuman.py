"""MakeHuman head instances: crop, proxy fitting, textures, landmarks (skip without assets)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from asgpose.synth.makehuman import load_assets
from asgpose.synth.mesh import AFLW21_NAMES, LANDMARK_NAMES
from asgpose.synth.mh_formats import Mhclo, fit_proxy, read_mhclo, read_obj
from tests.conftest import shared_path


@pytest.fixture(scope="module")
def assets():
    return load_assets(str(shared_path("assets", "makehuman")))


NEUTRAL_META = {"hair": "short02", "eye_color": "brown_eye", "neck": "fade"}


@pytest.fixture(scope="module")
def neutral(assets):
    """The base mesh with no morph, no expression (current engine version: canonical frame)."""
    return assets.build({}, {**NEUTRAL_META, "skin": assets.skins[0],
                             "eyebrows": assets.eyebrows[0]})


@pytest.fixture(scope="module")
def neutral_v4(assets):
    """The same in engine VERSION 4's recipe: MakeHuman's own axes, the gnathion as chin."""
    from asgpose.synth.makehuman import RECIPES

    return assets.build({}, {**NEUTRAL_META, "skin": assets.skins[0],
                             "eyebrows": assets.eyebrows[0]}, recipe=RECIPES["4"])


def test_fit_proxy_scales_offsets_with_the_mesh():
    coords = np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 3.0, 0], [0, 0, 4.0]])
    clo = Mhclo("t", "t.obj", refs=np.array([[0, 1, 2]]), weights=np.array([[0.5, 0.25, 0.25]]),
                offsets=np.array([[0.1, 0.2, 0.3]]),
                scales={0: (0, 1, 1.0), 1: (0, 2, 1.5), 2: (0, 3, 8.0)})
    p = fit_proxy(clo, coords)
    # weighted sum (0.5, 0.75, 0) + offsets * (2/1, 3/1.5, 4/8)
    assert p[0] == pytest.approx([0.5 + 0.2, 0.75 + 0.4, 0.15])
    # Stretching the mesh in x doubles the x scale only.
    c2 = coords * [2.0, 1.0, 1.0]
    assert fit_proxy(clo, c2)[0] == pytest.approx([1.0 + 0.4, 0.75 + 0.4, 0.15])


def test_read_mhclo_header_and_verts():
    d = shared_path("assets", "makehuman", "eyebrows", "eyebrow010")
    clo = read_mhclo(d / "eyebrow010.mhclo")  # its 'tag' line sits after 'verts 0'
    obj = read_obj(d / clo.obj_file)
    assert len(clo.refs) == len(obj.vertices) > 0
    assert clo.scales[0] == (5399, 11998, pytest.approx(1.4160))
    assert set(clo.scales) == {0, 1, 2}
    assert np.allclose(clo.weights.sum(axis=1), 1.0, atol=0.05)


def test_mesh_is_cropped_to_head_and_neck(assets, neutral):
    skin = neutral.faces[np.isin(neutral.face_material, [0, 2, 5])]
    v = neutral.vertices[np.unique(skin)]
    ext = v.max(axis=0) - v.min(axis=0)
    assert 0.14 < ext[0] < 0.22  # ear to ear, no shoulders (those are ~0.37 m)
    assert 0.25 < ext[1] < 0.34  # head top to the neck cut, no chest
    assert 8000 < len(skin) < 12000
    # The cut fades out: vertices on the cut are transparent, the face is opaque.
    assert neutral.vertex_alpha[np.unique(skin)].min() == 0.0
    assert neutral.vertex_alpha[neutral.landmarks["chin"]] == 1.0


def test_eyes_sit_in_the_eye_sockets(assets, neutral_v4):
    """Fitted eyeballs fill the base mesh's eye helpers (x, y extent and the cornea, 1 mm).

    The low-poly eye is only the front of the ball, so compare extents, not centroids; in
    MakeHuman's own axes, those of the helpers.
    """
    neutral = neutral_v4
    eye_f = neutral.faces[neutral.face_material == [m.kind for m in neutral.materials].index("eye")]
    ev = neutral.vertices[np.unique(eye_f)].astype(np.float64)
    z = np.load(Path(assets.root) / "3dobjs" / "base.npz")
    coord, fvert, group = z["coord"].astype(np.float64), z["fvert"], z["group"]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        hv = np.unique(fvert[group == assets.gid[f"helper-{side}-eye"]])
        centre_mh = 0.5 * (coord[assets.base_landmarks["ear_l"]].mean(0)
                           + coord[assets.base_landmarks["ear_r"]].mean(0))
        helper = (coord[hv] - centre_mh) * [0.1, -0.1, -0.1]
        mine = ev[np.sign(ev[:, 0]) == sign]
        assert mine[:, :2].min(0) == pytest.approx(helper[:, :2].min(0), abs=1e-3), side
        assert mine[:, :2].max(0) == pytest.approx(helper[:, :2].max(0), abs=1e-3), side
        assert mine[:, 2].min() == pytest.approx(helper[:, 2].min(), abs=1e-3), side


def test_brows_and_hair_are_fitted_where_they_belong(neutral):
    kinds = [m.kind for m in neutral.materials]
    lm = neutral.landmarks_head()
    brow = neutral.vertices[np.unique(neutral.faces[neutral.face_material == kinds.index("brow")])]
    hair = neutral.vertices[np.unique(neutral.faces[neutral.face_material == kinds.index("hair")])]
    eye_y = lm["left_eye_outer"][1]
    assert brow[:, 1].mean() < eye_y - 0.005  # above the eyes (y down)
    assert brow[:, 2].min() < lm["left_eye_outer"][2]  # on the front of the face
    assert hair[:, 1].min() < neutral.vertices[:, 1].min() + 0.02  # covers the top of the head
    lash = neutral.vertices[np.unique(neutral.faces[neutral.face_material == kinds.index("lash")])]
    for side, sign in (("left", 1), ("right", -1)):
        s = lash[np.sign(lash[:, 0]) == sign]
        inner, outer = lm[f"{side}_eye_inner"], lm[f"{side}_eye_outer"]
        assert np.abs(s[:, 1].mean() - 0.5 * (inner[1] + outer[1])) < 0.006  # along the lids
        assert min(abs(inner[0]), abs(outer[0])) - 0.004 < np.abs(s[:, 0]).mean() \
            < max(abs(inner[0]), abs(outer[0])) + 0.004


def test_textures_loaded(neutral):
    kinds = {m.kind: m for m in neutral.materials}
    for k in ("skin", "eye", "brow", "hair"):
        t = kinds[k].texture
        assert t.dtype == np.uint8 and t.shape == (512, 512, 4)
        # An image, not a flat fill (brows: dark colour everywhere, the shape is in alpha).
        assert (t[..., 3] if k == "brow" else t[..., :3]).std() > 5, k
    assert (kinds["hair"].texture[..., 3] < 128).mean() > 0.05  # hair cards need the alpha test
    assert (kinds["hair"].texture[..., 3] > 128).mean() > 0.05
    assert kinds["hair"].alpha_test > 0 and kinds["brow"].alpha_test > 0
    # Transparent texels carry the hair colour, not black (no dark fringes when blended).
    import cv2

    hair = kinds["hair"].texture
    solid = (hair[..., 3] > 200).astype(np.uint8)
    fringe = (cv2.dilate(solid, np.ones((5, 5), np.uint8)) > 0) & (hair[..., 3] < 20)
    assert hair[fringe][:, :3].mean() > 0.5 * hair[solid > 0][:, :3].mean()


def test_landmarks_by_geometry(neutral_v4):
    """In MakeHuman's own axes (VERSION 4's frame: the mesh is exactly symmetric there)."""
    neutral = neutral_v4
    lm = neutral.landmarks_head()
    skin = np.unique(neutral.faces[neutral.face_material == 0])
    v = neutral.vertices[skin]
    # Head frame: the nose tip is the most forward (-z) point of the face, at the midline.
    assert lm["nose_tip"][2] == pytest.approx(v[:, 2].min())
    assert abs(lm["nose_tip"][0]) < 1e-4 and abs(lm["chin"][0]) < 1e-4
    # Subject's left is +x; outer corners further out than inner; eyes level (symmetric base).
    assert lm["left_eye_outer"][0] > lm["left_eye_inner"][0] > 0 > lm["right_eye_inner"][0]
    assert lm["left_eye_outer"] == pytest.approx(lm["right_eye_outer"] * [-1, 1, 1], abs=1e-4)
    assert lm["mouth_left"] == pytest.approx(lm["mouth_right"] * [-1, 1, 1], abs=1e-4)
    # Vertical order (y down): eyes < nose tip < mouth < chin.
    assert lm["left_eye_outer"][1] < lm["nose_tip"][1] < lm["mouth_left"][1] < lm["chin"][1]
    # Sizes of an adult face.
    assert 0.08 < lm["left_eye_outer"][0] - lm["right_eye_outer"][0] < 0.11
    assert 0.04 < lm["mouth_left"][0] - lm["mouth_right"][0] < 0.065
    # The head centre is the origin, midway between the ears, behind the face.
    assert np.allclose(lm["head_center"], 0.0, atol=1e-6)
    pts = neutral.vertices[neutral.face_points]
    ears = pts[[AFLW21_NAMES.index("left_ear"), AFLW21_NAMES.index("right_ear")]]
    assert ears[:, 0] == pytest.approx([0.07, -0.07], abs=0.015)
    assert lm["nose_tip"][2] < -0.08  # ~ 10 cm in front of the ear axis


def test_same_seed_same_instance_and_image(assets):
    from asgpose import geometry
    from asgpose.synth.camera import perspective_camera
    from asgpose.synth.render import render_head

    a = assets.sample(np.random.default_rng(11))
    b = assets.sample(np.random.default_rng(11))
    c = assets.sample(np.random.default_rng(12))
    assert np.array_equal(a.vertices, b.vertices) and a.meta["skin"] == b.meta["skin"]
    assert not np.array_equal(a.vertices, c.vertices)
    cam = perspective_camera(320, 240)
    R = geometry.euler_deg_to_matrix([5.0, 30.0, 0.0])
    ra, rb = render_head(a, R, cam, size=96), render_head(b, R, cam, size=96)
    assert np.array_equal(ra.image, rb.image)
    assert set(a.landmarks) == set(LANDMARK_NAMES)


def test_random_identities_stay_plausible(assets):
    for seed in range(4):
        inst = assets.sample(np.random.default_rng(seed))
        lm = inst.landmarks_head()
        width = lm["left_eye_outer"][0] - lm["right_eye_outer"][0]
        assert 0.07 < width < 0.12, seed
        assert lm["nose_tip"][2] < lm["left_eye_inner"][2] < 0, seed
        assert np.isfinite(inst.vertices).all()


def test_bad_folder_is_a_clear_error(tmp_path):
    from asgpose.synth.makehuman import MakeHumanAssets

    with pytest.raises(FileNotFoundError, match="not a MakeHuman asset folder"):
        MakeHumanAssets(tmp_path)


def test_proxies_follow_the_morphs(assets):
    """Moving the eyes up carries the fitted eyeballs along (the scale rule has its own test)."""
    meta = {"skin": assets.skins[0], "hair": "none", "eyebrows": assets.eyebrows[0],
            "eye_color": "brown_eye", "neck": "fade"}
    base = assets.build({}, meta)
    moved = assets.build({"eyes/l-eye-trans-up": 1.0, "eyes/r-eye-trans-up": 1.0}, meta)
    kinds = [m.kind for m in base.materials]

    def eye_centre(inst, sign):
        e = inst.vertices[np.unique(inst.faces[inst.face_material == kinds.index("eye")])]
        e = e[np.sign(e[:, 0]) == sign].astype(np.float64)
        return 0.5 * (e.min(axis=0) + e.max(axis=0))

    for side, sign in (("left", 1), ("right", -1)):
        d_proxy = eye_centre(moved, sign) - eye_centre(base, sign)
        d_helper = _point(moved, f"{side}_eye_center") - _point(base, f"{side}_eye_center")
        assert np.linalg.norm(d_helper) > 0.002  # the morph really moved the eye helper
        assert d_proxy == pytest.approx(d_helper, abs=5e-4), side


def _point(inst, name: str) -> np.ndarray:
    return inst.vertices[inst.face_points[AFLW21_NAMES.index(name)]].astype(np.float64)


def test_chin_and_nose_base_points_of_the_base_mesh(assets, neutral_v4):
    """VERSION 5's chin point (menton) lies 2-3 mm below the 45-degree gnathion and behind
    it; the subnasale, a named pair of the head-frame fit, is the deepest point of the
    profile between nose tip and upper lip."""
    v = neutral_v4.vertices.astype(np.float64)  # y down, z back
    chin, menton = v[assets.named_vertex("chin")], v[assets.named_vertex("menton")]
    assert 0.002 < menton[1] - chin[1] < 0.003 and menton[2] > chin[2]
    assert abs(menton[0]) < 1e-4
    tip, sub = v[assets.named_vertex("nose_tip")], v[assets.named_vertex("subnasale")]
    mouth = v[assets.named_vertex("mouth_center")]
    assert tip[1] < sub[1] < mouth[1] and sub[2] > tip[2] + 0.01
    assert abs(sub[0]) < 1e-4


def test_frame_pitch_offset_tilts_the_canonical_head(assets):
    """frame_pitch_deg = 10: the head at R = I is the default head at pitch +10 (looks up)."""
    from asgpose import geometry
    from asgpose.synth.camera import perspective_camera
    from asgpose.synth.makehuman import MakeHumanAssets
    from asgpose.synth.render import render_head

    tilted = MakeHumanAssets(assets.root, frame_pitch_deg=10.0)
    meta = {"skin": assets.skins[0], "hair": "none", "eyebrows": None, "eye_color": None,
            "neck": "fade"}
    a, b = assets.build({}, meta), tilted.build({}, meta)
    cam = perspective_camera(200, 200)
    t = np.array([0.0, 0.0, 0.7])
    ra = render_head(a, geometry.euler_deg_to_matrix([10.0, 0, 0]), cam, t=t)
    rb = render_head(b, np.eye(3), cam, t=t)
    for k in ra.landmarks_2d:
        assert rb.landmarks_2d[k] == pytest.approx(ra.landmarks_2d[k], abs=1e-3), k
    assert np.array_equal(np.isnan(ra.face_points_2d), np.isnan(rb.face_points_2d))


@pytest.mark.parametrize("neck", ["fade", "collar"])
def test_faded_faces_do_not_write_depth(assets, neck):
    """Every face that is partly transparent (the neck fade) is blended, so it cannot hide
    the hair behind it; the opaque skin has full alpha."""
    inst = assets.sample(np.random.default_rng(3), neck=neck)
    a = inst.vertex_alpha[inst.faces].min(axis=1)
    blended = np.array([m.blend for m in inst.materials])[inst.face_material]
    assert (a < 1.0).any()
    assert blended[a < 1.0].all()
    kinds = np.array([m.kind for m in inst.materials])[inst.face_material]
    assert (a[(kinds == "skin") & ~blended] == 1.0).all()


def test_brow_points_lie_on_the_brows(neutral_v4):
    """The AFLW brow points are the ends and top of the drawn brow, not the forehead.

    Known answer: the frontal layout of AFLW's own labels (medians over the |yaw| < 12 faces of
    aflw-yaw-val, in units of the brows-to-chin box height): eye centres 0.17 below the box
    top, nose tip 0.48, mouth centre 0.70. The first landmark finder put the brow centres high
    on the forehead (eyes at 0.45), which framed every synthetic crop on the forehead.
    Checked in VERSION 4's recipe: VERSION 5 lowers the chin point by 2.4 mm (nose tip at
    0.426 on this head), and those medians mix every pitch (their eye-based nose ratio, 0.37,
    is that of real faces looking about 7 deg down), so they are no target for proportions.
    """
    neutral = neutral_v4
    kinds = [m.kind for m in neutral.materials]
    lm = dict(zip(AFLW21_NAMES, neutral.vertices[neutral.face_points].astype(np.float64),
                  strict=True))
    brow = neutral.vertices[np.unique(neutral.faces[neutral.face_material == kinds.index("brow")])]
    names = [n for n in AFLW21_NAMES if not n.endswith("_ear")]  # hidden in a frontal view
    y = {n: float(lm[n][1]) for n in names}  # y down
    top, height = min(y.values()), max(y.values()) - min(y.values())
    rel = {n: (v - top) / height for n, v in y.items()}
    assert rel["left_eye_center"] == pytest.approx(0.17, abs=0.05)
    assert rel["right_eye_center"] == pytest.approx(0.17, abs=0.05)
    assert rel["nose_tip"] == pytest.approx(0.48, abs=0.05)
    assert rel["mouth_center"] == pytest.approx(0.70, abs=0.05)
    assert rel["chin"] == pytest.approx(1.0)
    for side, sign in (("left", 1), ("right", -1)):
        b = brow[np.sign(brow[:, 0]) == sign]
        for part in ("inner", "center", "outer"):
            p = lm[f"{side}_brow_{part}"]
            # On the drawn brow (1.5 mm slack: the point is a skin vertex under the proxy).
            assert b[:, 0].min() - 0.015 < p[0] < b[:, 0].max() + 0.015, (side, part)
            assert b[:, 1].min() - 0.015 < p[1] < b[:, 1].max() + 0.015, (side, part)
        assert lm[f"{side}_brow_inner"][1] < lm[f"{side}_eye_inner"][1]  # above the eye
        assert abs(lm[f"{side}_brow_inner"][0]) < abs(lm[f"{side}_brow_outer"][0])


def _visible_names(inst, yaw: float) -> tuple[set[str], np.ndarray]:
    from asgpose import geometry
    from asgpose.synth.camera import perspective_camera
    from asgpose.synth.render import face_points_2d, place_head

    cam = perspective_camera(640, 480, 60.0)
    Q, t = place_head(inst, geometry.euler_deg_to_matrix(np.array([0.0, yaw, 0.0])), cam)
    pts = face_points_2d(inst, Q, t, cam)
    ok = np.isfinite(pts).all(axis=1)
    return {n for n, v in zip(AFLW21_NAMES, ok, strict=True) if v}, pts[ok]


def test_face_point_visibility_follows_aflw_annotation(assets):
    """Known answers from AFLW's own visibility marks (aflw-yaw-val, ``compare_domains.py``):
    frontal faces have both eyes, nose and mouth marked; at |yaw| 60-75 the near ear, nose tip,
    chin and mouth centre are marked (>= 95 %), the far eye corners and far ear are not (<= 5 %),
    and the box of the marked points is about as tall as wide (median h/w 1.04). The normal-based
    test this replaced dropped the ear and framed profiles in a box twice as tall as wide."""
    inst = assets.build({}, {"skin": assets.skins[0], "hair": "none",
                             "eyebrows": assets.eyebrows[0], "eye_color": "brown_eye",
                             "neck": "fade"})
    front, _ = _visible_names(inst, 0.0)
    assert {f"{s}_eye_{p}" for s in ("left", "right") for p in ("inner", "center", "outer")} \
        <= front
    assert {"nose_tip", "mouth_left", "mouth_center", "mouth_right", "chin"} <= front
    for yaw, near, far in ((70.0, "left", "right"), (-70.0, "right", "left")):
        vis, pts = _visible_names(inst, yaw)
        assert {f"{near}_ear", "nose_tip", "chin", "mouth_center", f"{near}_eye_center",
                f"{near}_eye_outer", f"mouth_{near}"} <= vis, yaw
        assert not ({f"{far}_ear", f"{far}_eye_outer", f"{far}_brow_outer", f"mouth_{far}"}
                    & vis), yaw
        w, h = np.ptp(pts, axis=0)
        assert 0.75 < h / w < 1.35, (yaw, h / w)


def test_version_7_frames_by_the_points_facing_the_camera(assets):
    """Engine VERSION 7's framing points (``render.facing_points_2d``), known answers on the
    base mesh: frontal, everything but the ears; at yaw +-70 the far brow, far mouth corner,
    far nostril and the chin (an outline point) drop, the ears never frame, the result mirrors
    between the two sides, and the box of the points is tall (h/w 1.55: the ear no longer
    widens it, as it does with the occlusion test's ~1.0)."""
    from asgpose import geometry
    from asgpose.synth.camera import perspective_camera
    from asgpose.synth.render import facing_points_2d, place_head

    inst = assets.build({}, {"skin": assets.skins[0], "hair": "none",
                             "eyebrows": assets.eyebrows[0], "eye_color": "brown_eye",
                             "neck": "fade"})
    cam = perspective_camera(640, 480, 60.0)

    def hidden(yaw: float) -> tuple[set[str], float]:
        Q, t = place_head(inst, geometry.euler_deg_to_matrix(np.array([0.0, yaw, 0.0])), cam)
        p = facing_points_2d(inst, Q, t, cam)
        ok = np.isfinite(p).all(axis=1)
        w, h = np.ptp(p[ok], axis=0)
        return {n for n, v in zip(AFLW21_NAMES, ok, strict=True) if not v}, h / w

    front, _ = hidden(0.0)
    assert front == {"left_ear", "right_ear"}
    mirror = {n: n.replace("left", "@").replace("right", "left").replace("@", "right")
              for n in AFLW21_NAMES}
    a, ha = hidden(70.0)
    b, hb = hidden(-70.0)
    assert {mirror[n] for n in a} == b
    far = "right"  # yaw +70 turns the subject's right side away (test above)
    assert {f"{far}_brow_outer", f"mouth_{far}", f"nose_{far}", "chin", "left_ear",
            "right_ear"} <= a
    assert not ({"left_eye_center", "left_eye_outer", "nose_tip", "mouth_center"} & a)
    assert 1.4 < ha < 1.7 and abs(ha - hb) < 0.01  # the base mesh is symmetric to 0.1 %


def test_version_7_changes_the_crop_only(makehuman_dir):
    """VERSION 7 is VERSION 6 framed differently: the same label, another crop box."""
    from asgpose.synth import engine

    a = engine.render_sample(3, 0, 48, heads=engine.HeadSource(str(makehuman_dir), version="6"))
    b = engine.render_sample(3, 0, 48, heads=engine.HeadSource(str(makehuman_dir), version="7"))
    assert np.array_equal(a.R, b.R) and np.array_equal(a.angles, b.angles)
    assert a.meta == b.meta
    assert not np.array_equal(a.image, b.image)
