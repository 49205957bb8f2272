"""Identities of asgpose.geometry against known answers (no data needed)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from asgpose import geometry as g

RNG_SEED = 0


def _angles(n: int, limit_deg: float, seed: int = RNG_SEED) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-limit_deg, limit_deg, size=(n, 3))


def _is_rotation(R: np.ndarray, tol: float = 1e-9) -> bool:
    eye = np.broadcast_to(np.eye(3), R.shape)
    ortho = np.abs(np.swapaxes(R, -1, -2) @ R - eye).max() < tol
    return bool(ortho and np.all(np.abs(np.linalg.det(R) - 1.0) < tol))


def test_elementary_rotations_are_right_handed():
    e0, e1, e2 = np.eye(3)
    q = np.pi / 2
    np.testing.assert_allclose(g.rot_z(q) @ e0, e1, atol=1e-12)
    np.testing.assert_allclose(g.rot_x(q) @ e1, e2, atol=1e-12)
    np.testing.assert_allclose(g.rot_y(q) @ e2, e0, atol=1e-12)


def test_euler_order_is_z_y_x():
    p, y, r = 0.3, -0.5, 0.7
    np.testing.assert_allclose(
        g.euler_to_matrix([p, y, r]), g.rot_z(r) @ g.rot_y(y) @ g.rot_x(p), atol=1e-15
    )


def test_euler_round_trip_below_90_deg():
    a = _angles(5000, 89.9)
    R = g.euler_deg_to_matrix(a)
    assert _is_rotation(R)
    np.testing.assert_allclose(g.matrix_to_euler_deg(R), a, atol=1e-7)


def test_euler_round_trip_keeps_batch_shape():
    a = _angles(24, 80).reshape(2, 3, 4, 3)
    R = g.euler_deg_to_matrix(a)
    assert R.shape == (2, 3, 4, 3, 3)
    np.testing.assert_allclose(g.matrix_to_euler_deg(R), a, atol=1e-8)


def test_matrix_to_euler_reproduces_any_rotation():
    R = g.random_rotations(2000, np.random.default_rng(1))
    a = g.matrix_to_euler(R)
    assert np.all(np.abs(a[:, 1]) <= np.pi / 2 + 1e-12)
    np.testing.assert_allclose(g.euler_to_matrix(a), R, atol=1e-9)


@pytest.mark.parametrize("yaw_deg", [90.0, -90.0])
def test_gimbal_lock_puts_everything_in_pitch(yaw_deg):
    p, r = 20.0, 35.0
    R = g.euler_deg_to_matrix([p, yaw_deg, r])
    e = g.matrix_to_euler_deg(R)
    # Only p - r (yaw +90) or p + r (yaw -90) is observable; roll is set to 0.
    expected_pitch = p - r if yaw_deg > 0 else p + r
    np.testing.assert_allclose(e, [expected_pitch, yaw_deg, 0.0], atol=1e-7)
    np.testing.assert_allclose(g.euler_to_matrix(np.deg2rad(e)), R, atol=1e-12)


def test_near_gimbal_lock_still_reproduces_the_matrix():
    R = g.euler_deg_to_matrix([12.0, 89.99999, -7.0])
    np.testing.assert_allclose(g.euler_to_matrix(g.matrix_to_euler(R)), R, atol=1e-7)


def test_nearest_rotation_keeps_rotations_and_rescales():
    R = g.random_rotations(50, np.random.default_rng(2))
    np.testing.assert_allclose(g.nearest_rotation(R), R, atol=1e-12)
    # Raw expected vectors are shorter than 1: the rotation is unchanged.
    np.testing.assert_allclose(g.nearest_rotation(0.3 * R), R, atol=1e-12)


def test_nearest_rotation_of_minus_identity_is_proper():
    Rn = g.nearest_rotation(-np.eye(3))
    assert _is_rotation(Rn)
    # The closest rotations to -I are the 180 deg turns: ||R + I||_F^2 = 4 for all of them.
    assert np.linalg.norm(Rn + np.eye(3)) ** 2 == pytest.approx(4.0)


def test_nearest_rotation_fixes_the_reflection_plain_svd_returns():
    rng = np.random.default_rng(3)
    R = g.random_rotations(200, rng)
    M = R @ np.diag([3.0, 2.0, -1.0]) + 0.01 * rng.normal(size=(200, 3, 3))
    U, _, Vt = np.linalg.svd(M)
    assert np.all(np.linalg.det(U @ Vt) < 0)  # the official code's SVD gives reflections
    Rn = g.nearest_rotation(M)
    assert _is_rotation(Rn)
    # Known answer: flipping the axis of the smallest singular value gives back R.
    assert g.geodesic_deg(Rn, R).max() < 3.0  # noise 0.01 on unit singular values: ~1 deg
    # And it is the closest proper rotation: no random rotation is closer.
    others = g.random_rotations(2000, rng)
    d_best = np.linalg.norm(M - Rn, axis=(1, 2))
    d_other = np.linalg.norm(M[:, None] - others[None], axis=(2, 3)).min(axis=1)
    assert np.all(d_best <= d_other + 1e-9)


def test_nearest_rotation_batch_shape():
    M = np.random.default_rng(4).normal(size=(2, 5, 3, 3))
    Rn = g.nearest_rotation(M)
    assert Rn.shape == M.shape and _is_rotation(Rn)


def test_geodesic_identities():
    rng = np.random.default_rng(5)
    R1, R2, S = (g.random_rotations(100, rng) for _ in range(3))
    theta = rng.uniform(0, 180, size=100)
    axis = rng.normal(size=(100, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q = np.concatenate([np.cos(np.deg2rad(theta) / 2)[:, None],
                        np.sin(np.deg2rad(theta) / 2)[:, None] * axis], axis=1)
    np.testing.assert_allclose(g.geodesic_deg(R1, R1 @ g.quaternion_to_matrix(q)), theta,
                               atol=1e-5)
    d = g.geodesic_deg(R1, R2)
    np.testing.assert_allclose(g.geodesic_deg(R2, R1), d, atol=1e-9)
    np.testing.assert_allclose(g.geodesic_deg(S @ R1, S @ R2), d, atol=1e-5)
    np.testing.assert_allclose(g.geodesic_deg(R1 @ S, R2 @ S), d, atol=1e-5)
    assert np.all(g.geodesic_deg(R1, R1) < 1e-5)  # the clip keeps arccos defined
    assert g.geodesic_deg(np.eye(3), g.rot_x(np.pi)) == pytest.approx(180.0)


def test_column_angles_known_answer_and_scale_invariance():
    R1 = g.random_rotations(10, np.random.default_rng(6))
    R2 = R1 @ g.rot_z(np.deg2rad(25.0))  # columns 0 and 1 turn by 25 deg about column 2
    np.testing.assert_allclose(g.column_angles_deg(R1, R2), np.tile([25.0, 25.0, 0.0], (10, 1)),
                               atol=1e-5)
    scaled = R1 * np.array([0.2, 0.5, 0.9])  # raw expected vectors of any length
    np.testing.assert_allclose(g.column_angles_deg(scaled, R2), g.column_angles_deg(R1, R2),
                               atol=1e-6)


def test_camera_orientation_is_an_involution_and_a_rotation():
    R = g.random_rotations(100, np.random.default_rng(7))
    Q = g.to_camera_orientation(R)
    assert _is_rotation(Q)
    np.testing.assert_allclose(g.from_camera_orientation(Q), R, atol=1e-12)
    np.testing.assert_allclose(Q, g.D @ np.swapaxes(R, -1, -2) @ g.D, atol=1e-15)


def test_camera_orientation_per_axis():
    # Q = D R^T D keeps yaw and roll and negates pitch (D is a half turn about x).
    a = np.deg2rad([10.0, 20.0, 30.0])
    Q = g.to_camera_orientation(g.euler_to_matrix(a))
    np.testing.assert_allclose(Q, g.rot_x(-a[0]) @ g.rot_y(a[1]) @ g.rot_z(a[2]), atol=1e-12)


def _hopenet_biwi_euler_deg(B: np.ndarray) -> np.ndarray:
    """The Hopenet / FSA-Net BIWI recipe, written independently of asgpose.geometry."""
    M = B.T
    pitch = np.arctan2(M[2, 1], M[2, 2])
    yaw = -np.arctan2(-M[2, 0], np.hypot(M[2, 1], M[2, 2]))
    roll = -np.arctan2(M[1, 0], M[0, 0])
    return np.rad2deg([pitch, yaw, roll])


def test_from_biwi_equals_the_hopenet_recipe():
    rng = np.random.default_rng(8)
    for B in g.random_rotations(200, rng):
        if abs(B[0, 2]) > 0.999:  # recipe's yaw near +-90: Euler angles ill-defined
            continue
        np.testing.assert_allclose(g.matrix_to_euler_deg(g.from_biwi(B)),
                                   _hopenet_biwi_euler_deg(B), atol=1e-7)


def _project(K, R_cv, t, X):
    p = (R_cv @ X.T).T + t
    return (p[:, :2] / p[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


@pytest.mark.parametrize("model_y_up", [True, False])
def test_from_opencv_pnp_recovers_the_pose(model_y_up):
    rng = np.random.default_rng(9)
    # A non-planar "face": x subject's left, y up, z out of the face (y-up model frame).
    X = rng.uniform(-80, 80, size=(30, 3)) * [1, 1, 0.5]
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    for ang in ([10, 30, -5], [-20, -50, 15], [0, 0, 0]):
        R = g.euler_deg_to_matrix(ang)
        # Camera sees X_F = R^T X (frame x right, y up, z toward viewer), X_cv = D X_F.
        R_cv_true = g.D @ R.T
        Xm = X if model_y_up else X @ g.D  # OpenCV-axes model: y down, z into the head
        if not model_y_up:
            R_cv_true = R_cv_true @ g.D
        t = np.array([10.0, -5.0, 900.0])
        uv = _project(K, R_cv_true, t, Xm)
        ok, rvec, _ = cv2.solvePnP(Xm, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        R_est = g.from_opencv_pnp(cv2.Rodrigues(rvec)[0], model_y_up=model_y_up)
        assert g.geodesic_deg(R_est, R) < 1e-3


def test_euler_errors_do_not_wrap_around():
    np.testing.assert_allclose(g.euler_errors_deg([0, 179, 0], [0, -179, 0]), [0, 358, 0])


def test_other_euler_branch_is_the_same_rotation():
    e = _angles(200, 170.0)
    alt = g.euler_other_branch_deg(e)
    np.testing.assert_allclose(g.euler_deg_to_matrix(alt), g.euler_deg_to_matrix(e), atol=1e-12)
    np.testing.assert_allclose(g.euler_other_branch_deg(alt), g.wrap_deg(e), atol=1e-9)
    # matrix_to_euler puts a yaw-95 head on the other branch: (180, 85, 180).
    far = g.matrix_to_euler_deg(g.euler_deg_to_matrix([0.0, 95.0, 0.0]))
    np.testing.assert_allclose(np.abs(far), [180, 85, 180], atol=1e-9)


def test_nearest_branch_errors_ignore_the_decomposition_jump():
    true = np.array([[5.0, 95.0, -3.0]])          # a label stored past 90 degrees of yaw
    pred = g.matrix_to_euler_deg(g.euler_deg_to_matrix([[6.0, 93.0, -1.0]]))
    assert g.euler_errors_deg(pred, true)[0, 0] > 170             # the papers' figure jumps
    np.testing.assert_allclose(g.euler_errors_nearest_branch_deg(pred, true), [[1, 2, 2]],
                               atol=1e-9)
    # Away from the jump it is the plain error, wrapped.
    np.testing.assert_allclose(g.euler_errors_nearest_branch_deg([[10, 20, 179]], [[0, 0, -179]]),
                               [[10, 20, 2]], atol=1e-9)


def test_pose_metrics_known_answer():
    R_true = np.repeat(np.eye(3)[None], 4, axis=0)
    R_pred = g.euler_deg_to_matrix(np.tile([10.0, 0.0, 0.0], (4, 1)))
    m = g.pose_metrics(R_pred, R_true)
    assert m["n"] == 4
    assert m["pitch"] == pytest.approx(10.0) and m["yaw"] == pytest.approx(0.0, abs=1e-9)
    assert m["mae"] == pytest.approx(10.0 / 3)
    assert m["geodesic"] == pytest.approx(10.0)
    assert (m["maev_left"], m["maev_down"], m["maev_front"]) == pytest.approx((0, 10, 10), abs=1e-6)
    assert m["maev"] == pytest.approx(20.0 / 3)


def test_quaternion_and_random_rotations():
    th = 0.8
    np.testing.assert_allclose(
        g.quaternion_to_matrix([np.cos(th / 2), 0, 0, np.sin(th / 2)]), g.rot_z(th), atol=1e-15
    )
    R = g.random_rotations(20000, np.random.default_rng(10))
    assert _is_rotation(R)
    assert np.abs(R.mean(axis=0)).max() < 0.02  # Haar measure has zero mean


def test_mirror_x_negates_yaw_and_roll_and_is_an_involution():
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(-80, 80, 40), rng.uniform(-85, 85, 40), rng.uniform(-80, 80, 40)]
    R = g.euler_deg_to_matrix(a)
    np.testing.assert_allclose(g.matrix_to_euler_deg(g.mirror_x(R)), a * [1, -1, -1], atol=1e-9)
    np.testing.assert_allclose(g.mirror_x(g.mirror_x(R)), R, atol=1e-15)
    assert np.allclose(np.linalg.det(g.mirror_x(R)), 1.0)


def test_flip_average_of_consistent_views_is_the_pose():
    """A mirrored crop that sees exactly the mirrored pose changes nothing; a symmetric
    crop (the mirror sees the same thing) averages to yaw = roll = 0."""
    R = g.euler_deg_to_matrix([12.0, -35.0, 8.0]) * 0.8  # raw vectors: shorter than 1
    np.testing.assert_allclose(g.flip_average(R, g.mirror_x(R)), R, atol=1e-15)
    sym = g.nearest_rotation(g.flip_average(R, R))
    p, y, r = g.matrix_to_euler_deg(sym)
    assert abs(y) < 1e-9 and abs(r) < 1e-9 and abs(p) > 1.0
