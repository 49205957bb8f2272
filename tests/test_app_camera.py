"""The head position estimates of ``asgapp.camera`` against identities: a known face at a
known translation, projected, is found again; the copied constants equal their sources."""

from __future__ import annotations

import numpy as np
import pytest
from asgapp import camera
from asgapp.camera import (
    FACE_POINTS_M,
    head_position,
    head_position_pnp,
    ray_rotation,
    translation_given_orientation,
)

from asgpose import geometry
from tests.conftest import shared_path

W, H, F = 640, 480, 600.0


def _project(X: np.ndarray, f: float = F) -> np.ndarray:
    """``(..., 3)`` camera-frame points -> ``(..., 2)`` pixels, principal point at the centre."""
    return np.stack([f * X[..., 0] / X[..., 2] + W / 2, f * X[..., 1] / X[..., 2] + H / 2], -1)


def _scene(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` heads: -> (camera-frame orientations Q ``(n, 3, 3)``, translations ``(n, 3)``,
    the apparent pose matrices a crop of each shows ``(n, 3, 3)``, as the model reports)."""
    rng = np.random.default_rng(seed)
    Q_app = geometry.to_camera_orientation(geometry.euler_deg_to_matrix(
        rng.uniform([-30, -60, -25], [30, 60, 25], (n, 3))))
    t = np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n),
                  rng.uniform(0.4, 2.5, n)], axis=1)
    Q = ray_rotation(t) @ Q_app
    return Q, t, geometry.from_camera_orientation(Q_app)


def _landmarks(Q: np.ndarray, t: np.ndarray) -> np.ndarray:
    return _project(np.einsum("kij,nj->kni", Q, FACE_POINTS_M) + t[:, None, :])


def test_translation_given_the_true_orientation_is_exact():
    Q, t, _ = _scene(50)
    got = translation_given_orientation(_landmarks(Q, t), Q, W, H, F)
    np.testing.assert_allclose(got, t, rtol=0, atol=1e-12)


def test_pnp_recovers_a_known_translation_from_the_apparent_pose():
    """The model reports the apparent pose; the refinement turns it along the ray (heads up to
    37 degrees off the axis here)."""
    Q, t, R_app = _scene(200, seed=1)
    got = head_position_pnp(_landmarks(Q, t), R_app, W, H, F)
    err = np.linalg.norm(got - t, axis=1) / np.linalg.norm(t, axis=1)
    assert err.max() < 3e-4 and np.median(err) < 1e-6
    # Without the turn the same faces read up to several per cent off.
    Q_app = geometry.to_camera_orientation(R_app)
    raw = translation_given_orientation(_landmarks(Q, t), Q_app, W, H, F)
    assert (np.linalg.norm(raw - t, axis=1) / np.linalg.norm(t, axis=1)).max() > 0.02


def test_a_frontal_face_on_the_axis():
    """R = I at (0, 0, Z): the centre's depth is Z, on the axis, whatever the focal length."""
    for f, z in ((400.0, 0.5), (1200.0, 3.0)):
        lm = _project(FACE_POINTS_M + [0.0, 0.0, z], f)[None]
        got = head_position_pnp(lm, np.eye(3)[None], W, H, f)[0]
        np.testing.assert_allclose(got, [0.0, 0.0, z], atol=1e-12)


def test_landmark_noise_moves_the_depth_in_proportion():
    """One pixel of landmark noise on a face about 60 px across (1.5 m at f = 600) moves its
    depth by a few per cent, not more."""
    Q, t, R_app = _scene(300, seed=2)
    t[:, 2] = 1.5
    Q = ray_rotation(t) @ geometry.to_camera_orientation(R_app)
    lm = _landmarks(Q, t) + np.random.default_rng(3).normal(0, 1.0, (300, 5, 2))
    dz = head_position_pnp(lm, R_app, W, H, F)[:, 2] / t[:, 2] - 1
    assert np.median(np.abs(dz)) < 0.03 and np.abs(np.median(dz)) < 0.01


def test_missing_or_degenerate_landmarks_give_nan():
    lm = np.full((2, 5, 2), np.nan)
    lm[1] = 100.0  # every point in one pixel
    with np.errstate(all="raise"):
        got = head_position_pnp(lm, np.stack([np.eye(3)] * 2), W, H, F)
    assert got.shape == (2, 3) and np.isnan(got).all()
    assert head_position_pnp(np.zeros((0, 5, 2)), np.zeros((0, 3, 3)), W, H, F).shape == (0, 3)


def test_ray_rotation_takes_the_axis_onto_the_ray():
    t = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [-1.0, 0.5, 0.2]])
    Rr = ray_rotation(t)
    np.testing.assert_allclose(Rr @ [0.0, 0.0, 1.0], t / np.linalg.norm(t, axis=1)[:, None],
                               atol=1e-12)
    np.testing.assert_allclose(Rr @ np.swapaxes(Rr, 1, 2), np.broadcast_to(np.eye(3), Rr.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rr), 1.0)
    np.testing.assert_array_equal(Rr[1], np.eye(3))


def test_ray_rotation_is_the_renderers():
    synth_camera = pytest.importorskip("asgpose.synth.camera",
                                       reason="needs the synthetic data modules")
    rng = np.random.default_rng(4)
    t = rng.normal(size=(100, 3))
    t[:, 2] = np.abs(t[:, 2]) + 0.05
    ours = ray_rotation(t)
    for k in range(len(t)):
        np.testing.assert_allclose(ours[k], synth_camera.ray_rotation(t[k]), atol=1e-14)


def test_box_position_is_unchanged():
    """The CSV's pos_* (the C++ client's too): z = f * FACE_HEIGHT_M / box height."""
    got = head_position(np.array([[300.0, 200.0, 380.0, 300.0]]), W, H, 500.0)[0]
    z = 500.0 * camera.FACE_HEIGHT_M / 100.0
    np.testing.assert_allclose(got, [(340 - 320) * z / 500, (250 - 240) * z / 500, z])


@pytest.mark.shared
def test_face_points_are_makehumans_default_human():
    """FACE_POINTS_M is the renderer's default human (table weights + proportion bias) in the
    canonical frame, about the head centre, within its 0.1 mm rounding and symmetrisation."""
    mh = pytest.importorskip("asgpose.synth.makehuman", reason="needs the synthetic data modules")
    from asgpose.synth.head_frame_table import REFERENCE_WEIGHTS

    assets = mh.MakeHumanAssets(shared_path("assets", "makehuman"), texture_size=16)
    weights = dict(REFERENCE_WEIGHTS)
    for name, value in mh.PROPORTION_BIAS.items():
        weights[name] = weights.get(name, 0.0) + value
    head = assets.build(weights, {"skin": assets.skins[0]})
    V = head.vertices.astype(np.float64)
    lm = head.landmarks_head()
    # build() appends the face-less points last: head centre, right and left eye centres.
    np.testing.assert_allclose(V[-3], 0.0, atol=1e-9)
    src = np.array([V[-2], V[-1], lm["nose_tip"], lm["mouth_right"], lm["mouth_left"]])
    np.testing.assert_allclose(FACE_POINTS_M, src, rtol=0, atol=1e-4)
