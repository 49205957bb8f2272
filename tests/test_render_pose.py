"""Rendered poses follow the project convention (geometry.py, FINDINGS.md signs)."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose import geometry
from asgpose.synth.camera import apparent_pose, perspective_camera, ray_rotation
from asgpose.synth.mesh import procedural_head
from asgpose.synth.render import (
    body_orientation,
    neck_weights,
    place_head,
    posed_vertices,
    render_head,
)
from tests.conftest import shared_path

CAM = perspective_camera(256, 256, fov_deg=40.0)



@pytest.fixture(scope="module", params=["procedural", "makehuman"])
def head(request):
    if request.param == "procedural":
        return procedural_head(seed=1)
    from asgpose.synth.makehuman import load_assets

    assets = load_assets(str(shared_path("assets", "makehuman")))
    # The neutral (symmetric) base head: sampled identities carry one-sided targets.
    return assets.build({}, {"skin": assets.skins[0], "hair": "none", "eyebrows": None,
                             "eye_color": assets.eye_colors[0], "neck": "fade"})


def _render(head, pitch=0.0, yaw=0.0, roll=0.0, **kw):
    return render_head(head, geometry.euler_deg_to_matrix([pitch, yaw, roll]), CAM, **kw)


def test_frontal_face_looks_at_camera(head):
    r = _render(head)
    lm = r.landmarks_2d
    # Nose tip in front of the head centre, eyes left/right of it (subject's left = image right).
    assert abs(lm["nose_tip"][0] - r.head_center_2d[0]) < 1.0
    assert lm["left_eye_outer"][0] > lm["left_eye_inner"][0] > lm["right_eye_inner"][0] \
        > lm["right_eye_outer"][0]
    assert lm["left_eye_outer"][1] == pytest.approx(lm["right_eye_outer"][1], abs=0.5)
    assert lm["nose_tip"][1] > lm["left_eye_inner"][1]
    assert lm["mouth_left"][1] > lm["nose_tip"][1]
    assert lm["chin"][1] > lm["mouth_left"][1]
    X = head.vertices @ r.Q.T + r.t
    assert X[head.landmarks["nose_tip"], 2] < r.t[2]  # nose toward the camera


def test_positive_yaw_moves_nose_to_image_left(head):
    base = _render(head).landmarks_2d["nose_tip"][0]
    for yaw in (20.0, 45.0):
        r = _render(head, yaw=yaw)
        shift = r.landmarks_2d["nose_tip"][0] - r.head_center_2d[0]
        assert shift < -5.0 and r.landmarks_2d["nose_tip"][0] < base - 5.0
    assert _render(head, yaw=-30.0).landmarks_2d["nose_tip"][0] > base + 5.0
    # In the pixels: the head is drawn where the nose tip projects.
    r = _render(head, yaw=45.0)
    x, y = np.round(r.landmarks_2d["nose_tip"]).astype(int)
    assert r.mask[y, max(x - 1, 0) : x + 2].any()


def test_positive_pitch_moves_nose_up(head):
    up = _render(head, pitch=25.0)
    down = _render(head, pitch=-25.0)
    n_up = up.landmarks_2d["nose_tip"][1] - up.head_center_2d[1]
    n_down = down.landmarks_2d["nose_tip"][1] - down.head_center_2d[1]
    assert n_up < n_down - 5.0


def test_positive_roll_tips_head_top_right(head):
    r = _render(head, roll=20.0)
    lm = r.landmarks_2d
    d = lm["left_eye_outer"] - lm["right_eye_outer"]
    slope = np.degrees(np.arctan2(d[1], d[0]))
    assert slope == pytest.approx(20.0, abs=1.5)  # image-right eye lower: clockwise on screen
    # In the pixels: the top of the head mask sits right of the head centre.
    ys, xs = np.nonzero(r.mask)
    top = xs[ys < ys.min() + 6].mean()
    assert top > r.head_center_2d[0] + 3.0


def test_landmarks_are_the_pinhole_projection(head):
    R = geometry.euler_deg_to_matrix([12.0, -33.0, 7.0])
    t = np.array([0.03, -0.02, 0.9])
    r = render_head(head, R, CAM, t=t)
    Q = geometry.to_camera_orientation(R)
    K = CAM.K
    for name, vid in head.landmarks.items():
        X = Q @ head.vertices[vid].astype(np.float64) + t
        p = K @ X
        assert r.landmarks_2d[name] == pytest.approx(p[:2] / p[2], abs=1e-3), name
    assert r.head_center_2d == pytest.approx((K @ t)[:2] / t[2], abs=1e-6)
    # The nose tip is drawn where it projects (a head pixel, nearer than the head centre).
    x, y = np.round(r.landmarks_2d["nose_tip"]).astype(int)
    assert r.mask[y, x]


def test_crop_render_matches_full_frame_crop(head):
    """size=S renders exactly what crop.crop of the full frame shows (same landmarks)."""
    from asgpose.crop import crop

    R = geometry.euler_deg_to_matrix([5.0, 30.0, -5.0])
    full = _render(head, 5.0, 30.0, -5.0)
    box = np.array([60.0, 50.0, 200.0, 210.0])
    small = render_head(head, R, CAM, size=96, crop_box=box)
    ref = crop(full.image, box, 96)
    diff = np.abs(small.image.astype(int) - ref.astype(int)).mean()
    assert diff < 12  # resampling vs rendering: close, not identical
    A = 96 / 140.0, 96 / 160.0
    p = full.landmarks_2d["nose_tip"]
    assert small.landmarks_2d["nose_tip"] == pytest.approx(
        [(p[0] - 60) * A[0], (p[1] - 50) * A[1]], abs=1e-6)


def test_default_crop_is_the_protocol_box(head):
    from asgpose.crop import LANDMARK_MARGIN

    r = _render(head, 0.0, 20.0, 0.0, size=128)
    x0, y0, x1, y1 = r.face_box
    w, h = x1 - x0, y1 - y0
    # The visible face points span the crop minus the margin on each side.
    assert x0 == pytest.approx(LANDMARK_MARGIN * w, abs=0.5)
    assert y0 == pytest.approx(LANDMARK_MARGIN * h, abs=0.5)
    assert w * (1 + 2 * LANDMARK_MARGIN) == pytest.approx(128, abs=0.5)


def test_apparent_pose_centred_equals_camera_pose():
    R = geometry.euler_deg_to_matrix([10.0, 20.0, -5.0])
    Q = geometry.to_camera_orientation(R)
    assert apparent_pose(Q, np.array([0, 0, 1.0])) == pytest.approx(R, abs=1e-12)
    assert apparent_pose(Q, np.array([0.3, 0.2, 1.0]), ortho=True) == pytest.approx(R)


def test_ray_rotation_is_minimal():
    t = np.array([0.3, -0.2, 0.9])
    Qr = ray_rotation(t)
    assert Qr @ [0, 0, 1.0] == pytest.approx(t / np.linalg.norm(t))
    assert np.linalg.det(Qr) == pytest.approx(1.0)
    angle = np.degrees(np.arccos(t[2] / np.linalg.norm(t)))
    assert geometry.geodesic_deg(np.eye(3), Qr) == pytest.approx(angle)  # no extra twist
    axis_q = np.array([Qr[2, 1] - Qr[1, 2], Qr[0, 2] - Qr[2, 0], Qr[1, 0] - Qr[0, 1]])
    assert abs(axis_q[2]) < 1e-12  # rotation axis perpendicular to the optical axis


def test_off_centre_label_is_what_the_crop_shows(head):
    """An off-centre head rendered with label L looks, in its crop, like label L centred."""
    L = geometry.euler_deg_to_matrix([10.0, 25.0, 0.0])
    t_off = np.array([0.3, 0.15, 0.8])  # ~22 degrees off axis
    ray_deg = np.degrees(np.arccos(t_off[2] / np.linalg.norm(t_off)))
    off = render_head(head, L, CAM, size=128, t=t_off, pose_frame="apparent")
    assert off.R == pytest.approx(L, abs=1e-9)
    assert geometry.geodesic_deg(off.R, geometry.from_camera_orientation(off.Q)) == \
        pytest.approx(ray_deg, abs=1e-6)
    centred = render_head(head, L, CAM, size=128, t=np.array([0, 0, np.linalg.norm(t_off)]))
    raw = render_head(head, geometry.from_camera_orientation(off.Q), CAM, size=128,
                      t=np.array([0, 0, np.linalg.norm(t_off)]))
    names = [k for k in head.landmarks if k != "head_center"]

    def layout(r):
        return np.array([r.landmarks_2d[k] for k in names])

    err_label = np.abs(layout(off) - layout(centred)).max()
    err_raw = np.abs(layout(off) - layout(raw)).max()
    assert err_label < 3.0  # perspective keeps a small residual
    assert err_raw > 3 * err_label


def test_back_view_falls_back_to_the_head_box(head):
    """From behind no face box exists: the default crop frames the projected head instead."""
    from asgpose.crop import LANDMARK_MARGIN
    from asgpose.synth.render import head_box

    r = _render(head, 0.0, 170.0, 0.0, size=64)
    assert r.mask.mean() > 0.1  # the head is in the picture, not a sliver of it
    full = _render(head, 0.0, 170.0, 0.0)
    hb = head_box(head, full.t, CAM)
    side = (hb[2] - hb[0]) * (1 + 2 * LANDMARK_MARGIN)
    assert r.camera.fx == pytest.approx(CAM.fx * 64 / side)


def test_neck_that_follows_the_head_is_the_rigid_head(head):
    R = geometry.euler_deg_to_matrix([10.0, 50.0, -5.0])
    Q, t = place_head(head, R, CAM, None, "camera")
    body = body_orientation(Q, R, 1.0)
    rigid, rigid_n = posed_vertices(head, head.vertices, Q), posed_vertices(head, head.normals, Q)
    twisted = posed_vertices(head, head.vertices, Q, body)
    twisted_n = posed_vertices(head, head.normals, Q, body)
    np.testing.assert_allclose(twisted, rigid, atol=1e-9)
    np.testing.assert_allclose(twisted_n, rigid_n, atol=1e-9)
    # follow = 0 leaves the pose-free orientation: facing the camera.
    np.testing.assert_allclose(body_orientation(Q, R, 0.0), np.eye(3), atol=1e-9)


def test_twisted_neck_spreads_the_turn_from_chin_to_cut(head):
    """A yaw of 60 deg on a still torso: each vertex turns by its weight x 60 deg about the
    vertical axis; the face above the chin turns with the head, the cut not at all."""
    R = geometry.euler_deg_to_matrix([0.0, 60.0, 0.0])
    Q, t = place_head(head, R, CAM, None, "camera")
    body = body_orientation(Q, R, 0.0)
    X = posed_vertices(head, head.vertices, Q, body) + t
    w = neck_weights(head)
    assert w.min() == 0.0 and w.max() == 1.0
    assert np.all(w[head.vertices[:, 1] <= head.vertices[head.landmarks["chin"], 1]] == 1.0)
    rigid = posed_vertices(head, head.vertices, Q) + t
    np.testing.assert_allclose(X[w == 1.0], rigid[w == 1.0], atol=1e-9)
    rest = head.vertices.astype(np.float64) @ body.T + t
    # Yaw is a turn about the camera's vertical (y) axis through the head centre.
    far = np.linalg.norm((rest - t)[:, [0, 2]], axis=1) > 0.01
    a, b = (rest - t)[far][:, [0, 2]], (X - t)[far][:, [0, 2]]
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    turned = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    np.testing.assert_allclose(turned, 60.0 * w[far], atol=1e-6)
    np.testing.assert_allclose(X[:, 1], rest[:, 1], atol=1e-9)
