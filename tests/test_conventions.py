"""The pose convention (docs/CONVENTIONS.md) checked on synthetic points and on real labels.

Real-data tests read ../shared/data/pose-fixtures and skip when it is absent.
"""

from __future__ import annotations

import csv
import itertools

import cv2
import numpy as np
import pytest
import scipy.io as sio

from asgpose import geometry as g
from asgpose.datasets import read_dataset
from asgpose.datasets.augment import flip_pose
from asgpose.datasets.w300lp import read_mat_label
from tests.conftest import shared_path

# 68-point (iBUG) indices, 0-based.
NOSE_TIP, EYE_OUTER_IMG_LEFT, EYE_OUTER_IMG_RIGHT, MOUTH_L, MOUTH_R = 30, 36, 45, 48, 54


def _mirror_permutation_68() -> np.ndarray:
    """Index map of the iBUG 68 points under a left/right mirror."""
    perm = np.arange(68)
    pairs = [(i, 16 - i) for i in range(8)]  # jaw
    pairs += [(17 + i, 26 - i) for i in range(5)]  # brows
    pairs += [(31, 35), (32, 34)]  # nostrils
    pairs += [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46)]  # eyes
    pairs += [(48, 54), (49, 53), (50, 52), (59, 55), (58, 56)]  # outer lips
    pairs += [(60, 64), (61, 63), (67, 65)]  # inner lips
    for a, b in pairs:
        perm[a], perm[b] = b, a
    return perm


# ---------------------------------------------------------------- synthetic, always run
def _image_xy(R: np.ndarray, model_point) -> np.ndarray:
    """Model point (x subject's left, y up, z out of the face) -> image offset (x right, y down)."""
    p = R.T @ np.asarray(model_point, dtype=np.float64)  # frame: x right, y up, z to viewer
    return np.array([p[0], -p[1]])


def test_positive_yaw_turns_the_nose_to_the_image_left():
    assert _image_xy(g.euler_deg_to_matrix([0, 40, 0]), [0, 0, 1])[0] < -0.6


def test_positive_pitch_looks_up():
    assert _image_xy(g.euler_deg_to_matrix([30, 0, 0]), [0, 0, 1])[1] < -0.4


def test_positive_roll_tips_the_head_top_to_the_image_right():
    top = _image_xy(g.euler_deg_to_matrix([0, 0, 20]), [0, 1, 0])
    assert top[0] > 0.3 and top[1] < 0
    # ... so the eye on the image's right (subject's left, +x) is lower (larger image y).
    assert _image_xy(g.euler_deg_to_matrix([0, 0, 20]), [1, 0, 0])[1] > 0.3


def test_rows_of_R_and_columns_of_Q_are_the_head_axes():
    R = g.euler_deg_to_matrix([25, 35, -15])
    Q = g.to_camera_orientation(R)
    # Rows of R: head left / up / front in (x right, y up, z toward viewer);
    # columns of Q: head left / down / back in OpenCV's (x right, y down, z forward).
    np.testing.assert_allclose(Q[:, 0], g.D @ R[0], atol=1e-12)
    np.testing.assert_allclose(Q[:, 1], -(g.D @ R[1]), atol=1e-12)
    np.testing.assert_allclose(Q[:, 2], -(g.D @ R[2]), atol=1e-12)
    # Frontal: left = image right, down = image down, back = away from the camera.
    np.testing.assert_allclose(g.to_camera_orientation(np.eye(3)), np.eye(3))


def test_flip_negates_yaw_and_roll_keeps_pitch():
    a = np.array([[20.0, 35.0, -12.0], [-40.0, -70.0, 25.0], [5.0, 0.0, 80.0]])
    R = g.euler_deg_to_matrix(a)
    np.testing.assert_allclose(g.matrix_to_euler_deg(flip_pose(R)), a * [1, -1, -1], atol=1e-9)
    np.testing.assert_allclose(flip_pose(flip_pose(R)), R, atol=1e-12)
    # The mirrored nose goes to the other side of the image.
    nose = _image_xy(R[0], [0, 0, 1])[0]
    assert _image_xy(flip_pose(R[0]), [0, 0, 1])[0] == pytest.approx(-nose)


def test_mirror_permutation_is_an_involution():
    perm = _mirror_permutation_68()
    np.testing.assert_array_equal(perm[perm], np.arange(68))
    assert perm[NOSE_TIP] == NOSE_TIP and perm[EYE_OUTER_IMG_LEFT] == EYE_OUTER_IMG_RIGHT


# ---------------------------------------------------------------- AFLW2000 fixtures
@pytest.fixture(scope="module")
def aflw16():
    """(landmarks (16, 68, 3) centred, frame x right / y up / z toward viewer; angles rad (16, 3);
    raw pt3d (16, 68, 3) in image pixels)."""
    d = shared_path("data", "pose-fixtures", "aflw2000-16")
    L, E, raw = [], [], []
    for f in sorted(d.glob("*.mat")):
        m = sio.loadmat(str(f))
        p = np.asarray(m["pt3d_68"], dtype=np.float64).T
        raw.append(p)
        q = p * [1.0, -1.0, 1.0]  # image y is down; pt3d_68's z already grows toward the viewer
        L.append(q - q.mean(axis=0))
        E.append(np.asarray(m["Pose_Para"], dtype=np.float64).reshape(-1)[:3])
    assert len(L) == 16
    return np.array(L), np.array(E), np.array(raw)


def _procrustes(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Rotation B (det +1) minimising ||Y - s B X|| for centred (N, 3) point rows."""
    return g.nearest_rotation(Y.T @ X)


def _canonical_shape(L: np.ndarray) -> np.ndarray:
    """Generalised Procrustes mean of the shapes (label-free): the frame is the first shape's."""
    C = L[0] / np.linalg.norm(L[0])
    for _ in range(10):
        aligned = np.array([p @ _procrustes(C, p) for p in L])
        aligned /= np.linalg.norm(aligned, axis=(1, 2), keepdims=True)
        C = aligned.mean(axis=0)
        C /= np.linalg.norm(C)
    return C


CONVENTIONS = {
    # name -> label angles (rad) -> A, the rotation with landmarks = s A model + t
    "project: A = R^T": lambda e: np.swapaxes(g.euler_to_matrix(e), -1, -2),
    "A = R": lambda e: g.euler_to_matrix(e),
    "yaw negated": lambda e: np.swapaxes(g.euler_to_matrix(e * [1, -1, 1]), -1, -2),
    "pitch negated": lambda e: np.swapaxes(g.euler_to_matrix(e * [-1, 1, 1]), -1, -2),
    "roll negated": lambda e: np.swapaxes(g.euler_to_matrix(e * [1, 1, -1]), -1, -2),
    "order X Y Z": lambda e: np.swapaxes(
        g.rot_x(e[..., 0]) @ g.rot_y(e[..., 1]) @ g.rot_z(e[..., 2]), -1, -2),
}


def _fit_errors(A_label: np.ndarray, A_best: np.ndarray) -> np.ndarray:
    """Degrees between the best fit and the label's rotation, after the one global rotation G
    between the Procrustes mean's frame and the model frame (3 dof for 16 x 3 constraints)."""
    G = g.nearest_rotation(np.einsum("nji,njk->ik", A_label, A_best))
    return g.geodesic_deg(A_best, A_label @ G)


def test_label_rotation_explains_the_3d_landmarks(aflw16):
    L, E, _ = aflw16
    C = _canonical_shape(L)
    A_best = np.array([_procrustes(C, p) for p in L])
    errs = {name: _fit_errors(conv(E), A_best) for name, conv in CONVENTIONS.items()}
    ours = errs.pop("project: A = R^T")
    # Measured: mean 1.2, max 2.5 deg (shape/expression differences between the faces).
    assert ours.mean() < 2.0 and ours.max() < 4.0, ours
    for name, e in errs.items():
        assert e.mean() > max(8.0, 4 * ours.mean()), (name, e.mean())


def test_relative_rotations_match_without_a_canonical_frame(aflw16):
    # R_i^T R_j = A_i A_j^T must equal the rotation that maps face j's landmarks onto face i's.
    L, E, _ = aflw16
    n = len(L)
    for name, conv in CONVENTIONS.items():
        A = conv(E)
        err = np.array([g.geodesic_deg(_procrustes(L[j], L[i]), A[i] @ A[j].T)
                        for i, j in itertools.combinations(range(n), 2)])
        if name.startswith("project"):
            assert err.mean() < 3.0 and err.max() < 6.0, err.max()  # measured 1.8 / 4.7
        else:
            assert err.mean() > 10.0, (name, err.mean())


def test_solvepnp_on_2d_landmarks_gives_the_label_rotation(aflw16):
    # 2D-only fit through geometry.from_opencv_pnp (the runtime-side conversion).
    L, E, raw = aflw16
    C = _canonical_shape(L) * 100.0  # y-up model frame (that of the first face)
    K = np.array([[1e4, 0, 225.0], [0, 1e4, 225.0], [0, 0, 1]])  # ~orthographic, as 3DDFA
    R_est = []
    for p in raw:
        # SQPnP: the iterative solver sometimes lands behind the camera at this focal length.
        ok, rvec, _ = cv2.solvePnP(C, p[:, :2].copy(), K, None, flags=cv2.SOLVEPNP_SQPNP)
        assert ok
        R_est.append(g.from_opencv_pnp(cv2.Rodrigues(rvec)[0], model_y_up=True))
    R_est, R = np.array(R_est), g.euler_to_matrix(E)
    err = [g.geodesic_deg(R_est[i].T @ R_est[j], R[i].T @ R[j])
           for i, j in itertools.combinations(range(len(R)), 2)]
    assert np.mean(err) < 4.0 and np.max(err) < 10.0, (np.mean(err), np.max(err))


def test_flip_label_explains_mirrored_landmarks(aflw16):
    L, E, _ = aflw16
    C = _canonical_shape(L)
    A_best = np.array([_procrustes(C, p) for p in L])
    A = np.swapaxes(g.euler_to_matrix(E), -1, -2)
    G = g.nearest_rotation(np.einsum("nji,njk->ik", A, A_best))
    perm = _mirror_permutation_68()
    mirrored = (L * [-1.0, 1.0, 1.0])[:, perm]  # image mirrored: x -> -x, left/right relabelled
    B = np.array([_procrustes(C, p) for p in mirrored])
    err_flip = g.geodesic_deg(B, np.swapaxes(flip_pose(g.euler_to_matrix(E)), -1, -2) @ G)
    err_keep = g.geodesic_deg(B, A @ G)
    assert err_flip.mean() < 4.0, err_flip
    assert err_keep.mean() > 3 * err_flip.mean() + 5.0


def test_signs_on_the_fixture_images(aflw16):
    _, E, raw = aflw16
    deg = np.rad2deg(E)
    pitch, yaw, roll = deg.T
    eyes = 0.5 * (raw[:, EYE_OUTER_IMG_LEFT] + raw[:, EYE_OUTER_IMG_RIGHT])
    nose_dx = raw[:, NOSE_TIP, 0] - eyes[:, 0]
    # Yaw > 0: nose tip left of the outer-eye-corner midpoint (image x grows to the right).
    turned = np.abs(yaw) > 10
    assert turned.sum() >= 10
    assert np.all(np.sign(nose_dx[turned]) == -np.sign(yaw[turned]))
    # Pitch > 0 (up): the nose tip climbs toward the eyes, relative to the mouth.
    mouth = 0.5 * (raw[:, MOUTH_L] + raw[:, MOUTH_R])
    ratio = (raw[:, NOSE_TIP, 1] - eyes[:, 1]) / (mouth[:, 1] - eyes[:, 1])
    assert np.corrcoef(pitch, ratio)[0, 1] < -0.8
    assert ratio[pitch > 15].max() < ratio[pitch < -10].min()
    # Roll > 0 (head top to the image right): the eye on the image's right is lower.
    dy = raw[:, EYE_OUTER_IMG_RIGHT, 1] - raw[:, EYE_OUTER_IMG_LEFT, 1]
    tilted = (np.abs(roll) > 5) & (np.abs(yaw) < 40) & (np.abs(pitch) < 40)
    assert tilted.sum() >= 5
    assert np.all(np.sign(dy[tilted]) == np.sign(roll[tilted]))


# ---------------------------------------------------------------- other sources
def test_300wlp_sample_parses():
    recs = read_dataset(shared_path("data", "pose-fixtures", "300w-lp"), "300wlp")
    assert len(recs) == 1 and recs[0].name == "IBUG_image_008_1_0"
    np.testing.assert_allclose(recs[0].euler_deg, [-7.6, -44.0, 3.2], atol=0.05)
    x0, y0, x1, y1 = recs[0].box
    assert 0 <= x0 < x1 <= 450 and 0 <= y0 < y1 <= 450
    # Yaw -44: the nose tip is right of the outer-eye-corner midpoint in its 68 pt2d points.
    pt2d = read_mat_label(recs[0].image.with_suffix(".mat")).pt2d
    assert pt2d.shape == (68, 2)
    eyes_x = 0.5 * (pt2d[EYE_OUTER_IMG_LEFT, 0] + pt2d[EYE_OUTER_IMG_RIGHT, 0])
    assert pt2d[NOSE_TIP, 0] - eyes_x > 10


def test_biwi_frame_euler_and_box():
    d = shared_path("data", "pose-fixtures", "biwi")
    (rec,) = read_dataset(d, "biwi")
    # Hopenet / FSA-Net values for 01/frame_00003 (also in headposeplus's Biwi_FSA-Net.npz).
    np.testing.assert_allclose(rec.euler_deg, [7.607, 3.291, -1.567], atol=1e-3)
    x0, y0, x1, y1 = rec.box
    assert 0.5 * (x0 + x1) == pytest.approx(341.7, abs=0.1)
    assert 0.5 * (y0 + y1) == pytest.approx(274.6, abs=0.1)
    # It contains most of opal23's face box (270, 177)-(414, 355) for this frame.
    ix = min(x1, 414) - max(x0, 270)
    iy = min(y1, 355) - max(y0, 177)
    assert ix * iy / ((414 - 270) * (355 - 177)) > 0.9


def test_panoptic_opal23_yaw_is_negated_on_read():
    f = shared_path("data", "pose-fixtures", "panoptic", "panoptic_sample_labels.txt")
    recs = read_dataset(f, "opal23")
    assert len(recs) == 4 and all(r.image.exists() for r in recs)
    opal = {"00_00": (-5.416, -8.887, -5.377), "00_02": (88.951, -82.172, 26.687)}
    for r in recs:
        cam = r.image.parent.name
        if cam in opal:
            yaw_o, pitch, roll = opal[cam]
            assert r.yaw_deg == pytest.approx(-yaw_o, abs=1e-3)
            assert g.geodesic_deg(r.R, g.euler_deg_to_matrix([pitch, -yaw_o, roll])) < 0.01
    by_cam = {r.image.parent.name: r for r in recs}
    # Row 2 of R is the face's forward axis in (x right, y up, z toward the viewer).
    assert by_cam["00_00"].R[2, 2] > 0.9  # facing the camera
    assert by_cam["00_01"].R[2, 2] < -0.5  # back of the head
    assert by_cam["00_02"].R[2, 0] > 0.9  # face points to the image's right (visual check)


def test_aflw_yaw_val_sign_on_its_landmarks():
    d = shared_path("data", "aflw-yaw-val")
    yaw, dx = [], []
    with open(d / "labels.csv", newline="") as f:
        for row in csv.DictReader(f):
            cols = ("lm08_x", "lm11_x", "lm15_x")  # eye centres, nose tip
            if all(row[c] for c in cols):
                yaw.append(float(row["yaw_deg"]))
                eyes_x = 0.5 * (float(row["lm08_x"]) + float(row["lm11_x"]))
                dx.append(float(row["lm15_x"]) - eyes_x)
    yaw, dx = np.array(yaw), np.array(dx)
    for sel, sign in ((yaw > 15, -1), (yaw < -15, 1)):
        assert sel.sum() > 500
        assert np.mean(np.sign(dx[sel]) == sign) > 0.9
