"""The head's 3-D position from its detector box: a pinhole camera and an assumed face size.

A single camera cannot measure distance; this estimate assumes every face is an adult's. The
YuNet box of a face spans about ``FACE_HEIGHT_M`` from brows to chin at the depth of the head
centre, so a box ``h`` pixels tall is at depth ``Z = f * FACE_HEIGHT_M / h``, with ``f`` the
focal length in pixels. The box height, not its width, because it changes least as the head
turns (yaw), the commonest motion. The box centre's ray gives ``X`` and ``Y``, with the
principal point at the image centre. ``docs/PIPELINE.md`` §4 states the same for the C++ client.

Calibration (``FACE_HEIGHT_M``): the committed sample clip, whose camera and head centres are
known (``asgpose.synth.video.plan_video``; 160 faces, median 0.185 m, std 4 %), and the one
real BIWI frame with a measured head centre (0.199 m).

A second estimate, :func:`head_position_pnp`, uses the five detector landmarks and the pose:
the head's rotation is known (the model's ``R``), so the translation that best lays a 3-D
five-point face (:data:`FACE_POINTS_M`) onto the landmarks is a linear least-squares problem
with a closed form. Why translation only, and not a full perspective-n-point solve seeded by
``R``: five nearly coplanar points with a few pixels of landmark noise pin the rotation down
poorly (a PnP rotation trades pitch against depth), the network's ``R`` is the better
rotation, and with ``R`` fixed the problem has one answer, needs no iteration and no
``cv2.solvePnP`` (whose solvers differ between OpenCV versions, which the C++ client could
not then match bit for bit). It still assumes the face's size, like the box estimate: the
model is an average adult's, so a child's face reads farther away.
"""

from __future__ import annotations

import math

import numpy as np

from asgpose import geometry

#: Box height of an adult face at the depth of the head centre, metres.
FACE_HEIGHT_M = 0.19
#: Horizontal field of view assumed when no focal length is given: a typical webcam
#: (Kinect v1, which BIWI used: 63 deg; the sample clip: 55 deg).
DEFAULT_FOV_DEG = 60.0


#: The five YuNet landmarks (``asgapp.sinks.LANDMARK_NAMES`` order: the subject's right eye,
#: left eye, nose tip, right and left mouth corners) on an average adult head, ``(5, 3)``
#: metres, in the head frame of the labels with OpenCV axes (x the subject's left, y down,
#: z into the head; ``docs/CONVENTIONS.md``) about the head centre (the midpoint of the ears,
#: what :func:`head_position` estimates and the renderer places). Eye points: the front of the
#: pupils. Source: MakeHuman's default human (CC0; ``asgpose.synth.head_frame_table``'s
#: ``REFERENCE_WEIGHTS`` plus the engine's ``makehuman.PROPORTION_BIAS``, which brings its
#: proportions to the canonical face's) built by ``asgpose.synth.makehuman`` in the canonical
#: face frame (engine VERSION 5): its ``right_eye_center``, ``left_eye_center``, ``nose_tip``,
#: ``mouth_right`` and ``mouth_left`` points, rounded to 0.1 mm with left and right made
#: symmetric (they are within 0.05 mm). Copied, not imported: the runtime has no
#: ``asgpose.synth``; ``tests/test_app_camera.py`` rebuilds them from the assets.
FACE_POINTS_M = np.array([
    [-0.0268, -0.0224, -0.0835],
    [0.0268, -0.0224, -0.0835],
    [0.0000, 0.0110, -0.1106],
    [-0.0251, 0.0414, -0.0907],
    [0.0251, 0.0414, -0.0907],
])


def focal_from_fov(width: int, fov_deg: float = DEFAULT_FOV_DEG) -> float:
    """Focal length in pixels of a ``width``-pixel image with horizontal field of view
    ``fov_deg``."""
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


def head_position(boxes: np.ndarray, width: int, height: int, focal_px: float) -> np.ndarray:
    """``(K, 4)`` detector boxes x0, y0, x1, y1 -> ``(K, 3)`` head positions in metres, in
    the OpenCV camera frame (x right, y down, z forward from the camera)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    # The same operations, in the same order, as the C++ client (identical doubles).
    z = focal_px * FACE_HEIGHT_M / (b[:, 3] - b[:, 1])
    x = ((b[:, 0] + b[:, 2]) / 2.0 - width / 2.0) * z / focal_px
    y = ((b[:, 1] + b[:, 3]) / 2.0 - height / 2.0) * z / focal_px
    return np.stack([x, y, z], axis=1)


def ray_rotation(t: np.ndarray) -> np.ndarray:
    """``(K, 3)`` points -> ``(K, 3, 3)``: the least rotation taking the optical axis
    ``(0, 0, 1)`` onto each point's ray (Rodrigues about ``z x d``, no twist about the ray).

    The pose model sees a crop, and a crop of a head off the optical axis looks like the view
    of a camera turned to look at it: the model's ``R`` is that apparent pose, and the head's
    orientation in the camera frame is ``ray_rotation(t) @ geometry.to_camera_orientation(R)``
    (the renderer labels its faces so: ``asgpose.synth.camera.apparent_pose``, whose
    ``ray_rotation`` this copies, vectorised, for the runtime that does not import
    ``asgpose.synth``; ``tests/test_app_camera.py`` compares them).
    """
    d = np.asarray(t, np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    axis = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)  # z x d
    s = np.linalg.norm(axis, axis=1)
    c = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(s[:, None] > 1e-12, axis / s[:, None], 0.0)
    K = np.zeros((len(d), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    out = np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * (K @ K)
    # On the axis: no turn (a point behind the camera is no face; it keeps the identity too).
    out[s <= 1e-12] = np.eye(3)
    return out


#: Passes of :func:`head_position_pnp` after the first: each turns the head's orientation
#: along the ray found by the pass before (a fixed point; the error shrinks about sixfold a
#: pass 35 degrees off the axis, faster nearer it). With 4, noise-free landmarks give the
#: translation within 1.5e-4 of the distance at 35 degrees, 1e-7 typically
#: (``tests/test_app_camera.py``). A fixed count, so that the C++ client can do the same.
PNP_REFINEMENTS = 4


def translation_given_orientation(landmarks: np.ndarray, Q: np.ndarray, width: int,
                                  height: int, focal_px: float) -> np.ndarray:
    """``(K, 5, 2)`` landmark pixels, ``(K, 3, 3)`` head orientations in the camera frame ->
    ``(K, 3)`` translations ``t`` (metres) that best lay :data:`FACE_POINTS_M` onto them.

    Point ``i`` lies at ``P_i + t``, ``P_i = Q X_i``; its image ray through the normalised
    coordinates ``(a_i, b_i) = ((u_i - w/2) / f, (v_i - h/2) / f)`` gives two equations linear
    in ``t``: ``t_x - a_i t_z = r_xi = a_i P_iz - P_ix`` and ``t_y - b_i t_z = r_yi = b_i P_iz -
    P_iy`` (the image-plane error times the point's depth; the five depths differ by a few per
    cent at arm's length, so this is the reprojection least squares to that order).
    Eliminating ``t_x`` and ``t_y``: ``t_z = -sum(da dr_x + db dr_y) / sum(da^2 + db^2)``,
    ``d`` the deviation from the five points' mean, then ``t_x = mean(r_x) + mean(a) t_z``,
    ``t_y = mean(r_y) + mean(b) t_z``: the depth is the landmarks' spread in the image against
    the model's. Landmarks that are NaN or all in one pixel give NaN.
    """
    lm = np.asarray(landmarks, np.float64).reshape(-1, 5, 2)
    P = np.einsum("kij,nj->kni", np.asarray(Q, np.float64).reshape(-1, 3, 3), FACE_POINTS_M)
    a = (lm[:, :, 0] - width / 2.0) / focal_px
    b = (lm[:, :, 1] - height / 2.0) / focal_px
    rx = a * P[:, :, 2] - P[:, :, 0]
    ry = b * P[:, :, 2] - P[:, :, 1]
    da, db = a - a.mean(axis=1, keepdims=True), b - b.mean(axis=1, keepdims=True)
    drx, dry = rx - rx.mean(axis=1, keepdims=True), ry - ry.mean(axis=1, keepdims=True)
    spread = (da * da + db * db).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(spread > 0, -(da * drx + db * dry).sum(axis=1) / spread, np.nan)
    x = rx.mean(axis=1) + a.mean(axis=1) * z
    y = ry.mean(axis=1) + b.mean(axis=1) * z
    return np.stack([x, y, z], axis=1)


def head_position_pnp(landmarks: np.ndarray, R: np.ndarray, width: int, height: int,
                      focal_px: float) -> np.ndarray:
    """``(K, 5, 2)`` landmark pixels and ``(K, 3, 3)`` pose matrices (the model's, apparent)
    -> ``(K, 3)`` head centres in metres, OpenCV camera frame (x right, y down, z forward),
    principal point at the image centre.

    :func:`translation_given_orientation` with the apparent orientation first, then
    :data:`PNP_REFINEMENTS` times with it turned along the ray to the last estimate
    (:func:`ray_rotation`). Without that turn a head 13 degrees off the axis (the sample clip's
    people) read 9 % too near instead of 5 % (``scripts/check_position.py``).
    """
    Q_app = geometry.to_camera_orientation(np.asarray(R, np.float64).reshape(-1, 3, 3))
    t = translation_given_orientation(landmarks, Q_app, width, height, focal_px)
    for _ in range(PNP_REFINEMENTS):
        ok = np.isfinite(t).all(axis=1)
        Q = Q_app.copy()
        Q[ok] = ray_rotation(t[ok]) @ Q_app[ok]
        t = translation_given_orientation(landmarks, Q, width, height, focal_px)
    return t
