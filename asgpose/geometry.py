"""Rotation geometry in plain numpy: the one home for every Python part (training, runtime, tests).

The project's pose convention (see ``docs/CONVENTIONS.md``):

* ``(pitch, yaw, roll)`` are the 300W-LP / AFLW2000 ``Pose_Para[:3]`` angles.
* The pose matrix is ``R = Rz(roll) @ Ry(yaw) @ Rx(pitch)`` with standard right-handed
  elementary rotations (6DRepNet's ``get_R``). Its columns are what the network predicts
  (the paper's "left, down, front" vectors). 3DDFA's landmarks obey ``X = s R^T X_model + t``
  in the frame x right, y up, z toward the viewer: the *rows* of R are the head's left, up
  and forward axes in that frame (checked on AFLW2000, ``tests/test_conventions.py``).
* Signs: yaw > 0 turns the nose to the image's left, pitch > 0 looks up, roll > 0 tips the
  top of the head to the image's right.
* The physical orientation of the head in the OpenCV camera frame (x right, y down,
  z forward) is ``Q = D @ R.T @ D`` with ``D = diag(1, -1, -1)``; the columns of ``Q`` are
  the head's own axes (subject's left, down, back of the head) seen by the camera.
  BIWI's matrices are such ``Q`` matrices (``from_biwi`` equals the Hopenet / FSA-Net recipe).

Every function accepts arbitrary leading batch dimensions: shapes are written ``(..., 3, 3)``.
Angles are radians unless a name says ``deg``.
"""

from __future__ import annotations

import math

import numpy as np

#: Flips y and z: maps the "x right, y up, z toward viewer" frame to OpenCV's camera frame.
D = np.diag([1.0, -1.0, -1.0])


def rot_x(a: np.ndarray | float) -> np.ndarray:
    """Right-handed rotation about x. ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(a: np.ndarray | float) -> np.ndarray:
    """Right-handed rotation about y. ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(a: np.ndarray | float) -> np.ndarray:
    """Right-handed rotation about z. ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


def euler_to_matrix(angles: np.ndarray) -> np.ndarray:
    """``(..., 3)`` (pitch, yaw, roll) in radians -> ``(..., 3, 3)`` pose matrix R.

    ``R = Rz(roll) @ Ry(yaw) @ Rx(pitch)``.
    """
    angles = np.asarray(angles, dtype=np.float64)
    return rot_z(angles[..., 2]) @ rot_y(angles[..., 1]) @ rot_x(angles[..., 0])


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` pose matrix -> ``(..., 3)`` (pitch, yaw, roll) in radians.

    Inverse of :func:`euler_to_matrix` with yaw in [-pi/2, pi/2]. At gimbal lock
    (|yaw| = 90 deg) pitch and roll are not separable: roll is set to 0 and the whole
    in-plane angle goes to pitch.
    """
    R = np.asarray(R, dtype=np.float64)
    sy = np.sqrt(R[..., 2, 1] ** 2 + R[..., 2, 2] ** 2)
    locked = sy < 1e-6
    pitch = np.where(locked, np.arctan2(-R[..., 1, 2], R[..., 1, 1]),
                     np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.arctan2(-R[..., 2, 0], sy)
    roll = np.where(locked, 0.0, np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([pitch, yaw, roll], axis=-1)


def euler_deg_to_matrix(pitch_yaw_roll_deg: np.ndarray) -> np.ndarray:
    """Degrees version of :func:`euler_to_matrix`."""
    return euler_to_matrix(np.deg2rad(np.asarray(pitch_yaw_roll_deg, dtype=np.float64)))


def matrix_to_euler_deg(R: np.ndarray) -> np.ndarray:
    """Degrees version of :func:`matrix_to_euler`: ``(..., 3)`` (pitch, yaw, roll)."""
    return np.rad2deg(matrix_to_euler(R))


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Closest proper rotation (Frobenius norm) to ``M``: ``(..., 3, 3)`` -> ``(..., 3, 3)``.

    SVD with the determinant correction: the official ASG-LDL code omits it and can
    return a reflection (det = -1), which is not a pose.
    """
    M = np.asarray(M, dtype=np.float64)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


#: The horizontal mirror ``x -> -x`` of the image, acting on pose matrices (see ``mirror_x``).
MIRROR_X = np.diag([-1.0, 1.0, 1.0])


def mirror_x(M: np.ndarray) -> np.ndarray:
    """The pose seen in the horizontally mirrored image: ``F M F``, ``F = diag(-1, 1, 1)``.

    Yaw and roll change sign, pitch is kept; its own inverse. Holds for rotations and for the
    network's raw expected-vector matrices alike (both are linear in the image frame).
    ``(..., 3, 3)``.
    """
    return MIRROR_X @ np.asarray(M, dtype=np.float64) @ MIRROR_X


def flip_average(M: np.ndarray, M_mirrored: np.ndarray) -> np.ndarray:
    """Test-time flip averaging: the raw matrix of a crop and the mirrored crop's raw matrix,
    mapped back and averaged *before* the nearest rotation: ``(M + F M' F) / 2``.

    The mean of the two raw matrices, not of two rotations: it needs no rotation averaging,
    and a confident head outweighs an unsure one as the vector norms say. ``(..., 3, 3)``.
    """
    return 0.5 * (np.asarray(M, dtype=np.float64) + mirror_x(M_mirrored))


def weak_perspective_fit(u: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """A rigid point set seen by a scaled orthographic camera: ``u ~ s A X + c``.

    ``u`` ``(..., K, 2)`` image points, ``X`` ``(K, 3)`` model points (``K >= 4``, not
    coplanar) -> ``A`` ``(..., 2, 3)`` (orthonormal rows: the first two rows of the model's
    rotation into the image), ``s`` ``(...)`` and the residual ``u - (s A X + c)``
    ``(..., K, 2)``. The linear map is the least-squares one (``(Xc^T Xc)^-1 Xc^T uc``, centred
    points); ``A`` and ``s`` are its nearest scaled projection (SVD: ``U V^T`` and the mean
    singular value). ``cpp/src/geometry.cpp`` computes the same expressions.
    """
    u = np.asarray(u, np.float64)
    X = np.asarray(X, np.float64)
    uc = u - u.mean(axis=-2, keepdims=True)
    Xc = X - X.mean(axis=0)
    Mt = np.linalg.solve(Xc.T @ Xc, Xc.T) @ uc  # (..., 3, 2): uc ~ Xc Mt
    U, S, Vt = np.linalg.svd(np.swapaxes(Mt, -1, -2), full_matrices=False)
    A = U @ Vt
    s = S.mean(axis=-1)
    return A, s, uc - s[..., None, None] * (Xc @ np.swapaxes(A, -1, -2))


def points_residual(u: np.ndarray, X: np.ndarray) -> np.ndarray:
    """How far image points ``u`` ``(..., K, 2)`` are from any scaled orthographic view of the
    rigid ``X`` ``(K, 3)``: the RMS of :func:`weak_perspective_fit`'s residual over its scale,
    ``(...)``, in the template's units; 0 for an exact view, whatever its rotation, scale and
    shift."""
    _, s, r = weak_perspective_fit(u, X)
    rms = np.sqrt((r ** 2).sum(axis=-1).mean(axis=-1))
    return rms / np.maximum(s, 1e-12)


def to_camera_orientation(R: np.ndarray) -> np.ndarray:
    """Pose matrix R -> head orientation Q in the OpenCV camera frame: ``Q = D R^T D``.

    Columns of Q: the head's left (subject's left), down and back axes, in camera
    coordinates (x right, y down, z forward). ``(..., 3, 3)``.
    """
    R = np.asarray(R, dtype=np.float64)
    return D @ np.swapaxes(R, -1, -2) @ D


def from_camera_orientation(Q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_camera_orientation` (it is its own inverse). ``(..., 3, 3)``."""
    return to_camera_orientation(Q)


def from_biwi(R_biwi: np.ndarray) -> np.ndarray:
    """BIWI ``frame_XXXXX_pose.txt`` 3x3 matrix -> project pose matrix.

    Equals the Hopenet / FSA-Net Euler recipe (M = R^T, yaw and roll negated) in closed
    form: BIWI stores the head orientation in the camera frame, i.e. a Q matrix.
    """
    return from_camera_orientation(R_biwi)


def from_opencv_pnp(R_cv: np.ndarray, model_y_up: bool = True) -> np.ndarray:
    """``cv2.Rodrigues(rvec)`` of a ``solvePnP`` fit -> project pose matrix.

    ``model_y_up``: the 3D model points are given with x to the subject's left (image
    right when frontal), y up and z out of the face (BFM, MediaPipe canonical model).
    Otherwise the model uses OpenCV's axes (x subject's left, y down, z into the head).
    """
    R_cv = np.asarray(R_cv, dtype=np.float64)
    Q = R_cv @ D if model_y_up else R_cv
    return from_camera_orientation(Q)


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle of the relative rotation ``R1^T R2`` in degrees. ``(..., 3, 3)`` x2 -> ``(...)``."""
    R1, R2 = np.asarray(R1, dtype=np.float64), np.asarray(R2, dtype=np.float64)
    tr = np.einsum("...ij,...ij->...", R1, R2)
    return np.rad2deg(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def column_angles_deg(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle between corresponding columns, degrees. ``(..., 3, 3)`` x2 -> ``(..., 3)``.

    Columns need not be unit length (raw expected vectors are fine).
    """
    R1, R2 = np.asarray(R1, dtype=np.float64), np.asarray(R2, dtype=np.float64)
    dot = np.einsum("...ij,...ij->...j", R1, R2)
    n = np.linalg.norm(R1, axis=-2) * np.linalg.norm(R2, axis=-2)
    return np.rad2deg(np.arccos(np.clip(dot / np.maximum(n, 1e-12), -1.0, 1.0)))


def euler_errors_deg(pred_deg: np.ndarray, true_deg: np.ndarray) -> np.ndarray:
    """Absolute per-angle errors, degrees, **without** wrap-around (as the papers do).

    ``(..., 3)`` x2 -> ``(..., 3)`` in (pitch, yaw, roll) order.
    """
    return np.abs(np.asarray(pred_deg, dtype=np.float64) - np.asarray(true_deg, dtype=np.float64))


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles in degrees mapped to [-180, 180)."""
    return (np.asarray(a, dtype=np.float64) + 180.0) % 360.0 - 180.0


def euler_other_branch_deg(pitch_yaw_roll_deg: np.ndarray) -> np.ndarray:
    """The second Euler triplet of the same rotation: ``(p, y, r) -> (p+180, 180-y, r+180)``.

    ``(..., 3)`` -> ``(..., 3)``, pitch and roll wrapped to [-180, 180), yaw to [-180, 180)
    (``180 - y`` for y >= 0, ``-180 - y`` below). Both triplets give the same matrix;
    :func:`matrix_to_euler` returns the one with |yaw| <= 90.
    """
    e = np.asarray(pitch_yaw_roll_deg, dtype=np.float64)
    yaw = np.where(e[..., 1] >= 0, 180.0, -180.0) - e[..., 1]
    return np.stack([wrap_deg(e[..., 0] + 180.0), yaw, wrap_deg(e[..., 2] + 180.0)], axis=-1)


def euler_errors_nearest_branch_deg(pred_deg: np.ndarray, true_deg: np.ndarray) -> np.ndarray:
    """Per-angle errors, degrees, wrapped, with the prediction's Euler triplet nearest the label.

    ``(..., 3)`` x2 -> ``(..., 3)``. Unlike :func:`euler_errors_deg` (the papers' figure) it
    does not jump by ~180 degrees in pitch and roll when a label and a prediction near
    |yaw| = 90 fall on different branches of the decomposition: a diagnostic, not a benchmark
    figure.
    """
    true = np.asarray(true_deg, dtype=np.float64)
    pred = np.asarray(pred_deg, dtype=np.float64)
    e1 = np.abs(wrap_deg(pred - true))
    e2 = np.abs(wrap_deg(euler_other_branch_deg(pred) - true))
    return np.where(e1.sum(-1, keepdims=True) <= e2.sum(-1, keepdims=True), e1, e2)


def pose_metrics(R_pred: np.ndarray, R_true: np.ndarray) -> dict[str, float]:
    """Benchmark figures for ``(N, 3, 3)`` predicted and true pose matrices.

    Returns ``pitch``, ``yaw``, ``roll`` (MAE, degrees), ``mae`` (their mean), ``maev``
    (mean angle between corresponding columns), ``maev_left/down/front`` and ``geodesic``.
    """
    R_pred, R_true = np.asarray(R_pred), np.asarray(R_true)
    err = euler_errors_deg(matrix_to_euler_deg(R_pred), matrix_to_euler_deg(R_true))
    col = column_angles_deg(R_pred, R_true)
    out = {
        "n": int(len(R_true)),
        "pitch": float(err[:, 0].mean()),
        "yaw": float(err[:, 1].mean()),
        "roll": float(err[:, 2].mean()),
    }
    out["mae"] = (out["pitch"] + out["yaw"] + out["roll"]) / 3.0
    out["maev"] = float(col.mean())
    for k, name in enumerate(("left", "down", "front")):
        out[f"maev_{name}"] = float(col[:, k].mean())
    out["geodesic"] = float(geodesic_deg(R_pred, R_true).mean())
    return out


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rotations uniform on SO(3) (normalised Gaussian quaternions). -> ``(n, 3, 3)``."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return quaternion_to_matrix(q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternion (w, x, y, z) -> ``(..., 3, 3)`` rotation."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` -> rotation vector ``(3,)`` (axis * angle, angle in [0, pi])."""
    R = np.asarray(R, np.float64)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * v
    if angle > math.pi - 1e-4:
        # Near pi the antisymmetric part vanishes: take the axis from R + I.
        M = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(M)))
        axis = M[:, k] / math.sqrt(max(M[k, k], 1e-12))
        if np.dot(axis, v) < 0:
            axis = -axis
        return axis * angle
    return v * (angle / (2.0 * math.sin(angle)))


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` -> rotation ``(3, 3)`` (Rodrigues)."""
    w = np.asarray(w, np.float64)
    angle = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-9:
        return np.eye(3) + K
    K /= angle
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)
