"""The upper body of engine VERSION 6: the part of MakeHuman's whole-body mesh kept below the
head, how the neck bends and twists between the head and a torso with its own orientation,
and how that orientation is drawn.

The head is placed as in every version (``X_cam = Q X + t``) and the label stays the head's
pose. The torso's camera-frame orientation is ``B = Q Qrel^T``, ``Qrel`` being the head's
orientation relative to the torso (:func:`sample_torso_turn`). With ``(k, theta)`` the
axis and angle of ``Qrel``, vertex ``i`` with neck weight ``w_i`` (1 on the head, 0 on the
torso) is placed at

    X_cam_i = B Rot(k, w_i theta) (X_i - p) + Q p + t

about a pivot ``p`` in the neck: ``w = 1`` gives ``Q X + t`` exactly (the head, its face
points and so its label do not move when the torso turns), ``w = 0`` the torso turned by ``B``
about the pivot, and the neck in between one continuous surface (each vertex turns by its own
angle about one axis, so a twist does not collapse the neck as blending matrices would).

Heights and positions here are MakeHuman's (decimetres, x = subject's left, y up, z forward).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from asgpose import geometry

#: Body vertices kept below the head: above TORSO_CUT_Y (dm; the chin is at 6.2, the shoulder
#: tops at 5.6, the chest at 4) and within ARM_CUT_X of the midline (the upper arms, cut above
#: the elbows). The runtime's crop (2.2 face boxes) reaches about 1.5 dm below the chin, so the
#: cuts stay outside it but for views from far below.
TORSO_CUT_Y, ARM_CUT_X = 3.2, 3.0
#: Vertices below this height (dm) follow the torso only: the shoulders' line, a little
#: below where the neck meets them (5.7), so that a 70-degree twist spreads over 7 cm of neck.
NECK_BASE_Y = 5.5
#: The neck's pivot (dm): on the cervical spine's line (behind the neck column's centre at
#: z = 0.22), half way between the neck base and the head centre (7.1), so that a nod moves
#: the head forward over the chest as the neck's joints do together.
PIVOT_MH = (0.0, 6.35, 0.1)
#: Limits (degrees) of the head's turn relative to the torso: a neck turns about 70 degrees
#: either way, bends about 40 forward or back and 20 to the side (with the torso still).
REL_PITCH_MAX, REL_YAW_MAX, REL_ROLL_MAX = 40.0, 70.0, 20.0
#: Spread of the relative turn (the tanh's input std): a median |yaw| of about 25 degrees.
REL_SPREAD = (0.45, 0.55, 0.4)
#: Faces within this surface distance (dm) of the torso's cuts are drawn two-sided and dark
#: inside: a view into a cut sees the inside, not the background.
CUT_RIM_DM = 0.5


def torso_keep(coord: np.ndarray) -> np.ndarray:
    """Vertices of the upper body VERSION 6 keeps. ``(V, 3)`` MakeHuman coords -> ``(V,)`` bool."""
    return (coord[:, 1] > TORSO_CUT_Y) & (np.abs(coord[:, 0]) < ARM_CUT_X)


def neck_weights(y: np.ndarray, y_chin: float, y_base: float = NECK_BASE_Y) -> np.ndarray:
    """How much of the head's turn each vertex follows, from its height. ``(V,)`` -> ``(V,)``.

    1 at and above the chin point's height ``y_chin`` (so every face point turns with the head
    exactly), 0 at and below the neck base, smoothstep between (no crease where the neck meets
    the head or the shoulders).
    """
    u = np.clip((np.asarray(y, np.float64) - y_base) / max(y_chin - y_base, 1e-6), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def sample_torso_turn(rng: np.random.Generator) -> np.ndarray:
    """The head's pose relative to the torso: ``(3,)`` pitch, yaw, roll degrees (project
    convention, so yaw > 0 turns the head toward the subject's right of the shoulders).

    Each angle is ``limit * tanh(N(0, spread))``: bounded by the neck's range
    (:data:`REL_PITCH_MAX`, ...), smooth up to it, most turns moderate.
    """
    limits = np.array([REL_PITCH_MAX, REL_YAW_MAX, REL_ROLL_MAX])
    return limits * np.tanh(rng.normal(0.0, REL_SPREAD))


def torso_orientation(Q: np.ndarray, turn_deg: np.ndarray) -> np.ndarray:
    """Camera-frame orientation ``(3, 3)`` of the torso for the head's ``Q`` and the head's
    relative pose ``turn_deg`` (pitch, yaw, roll): ``B = Q Qrel^T``."""
    Qrel = geometry.to_camera_orientation(geometry.euler_deg_to_matrix(turn_deg))
    return np.asarray(Q, np.float64) @ Qrel.T


@njit(cache=True)
def _bend_neck(X, w, p, B, k, theta, Qp, out):
    """:func:`articulate`'s per-vertex maths, over the vertices with weight below 1 (those at
    1 keep ``out``'s ``X Q^T``): ``out_i = B Rot(k, w_i theta) (X_i - p) + Q p``.

    One pass without temporaries: numpy's masked version cost 1.2 ms a call (three calls a
    sample), this a few microseconds, whatever the turn (no threshold: the neck stays a
    continuous function of the turn)."""
    for i in range(X.shape[0]):
        wi = w[i]
        if wi >= 1.0:
            continue
        y0, y1, y2 = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        if wi > 0.0:
            # Rodrigues: Y about k by its own angle phi.
            phi = wi * theta
            c, s = np.cos(phi), np.sin(phi)
            kd = (k[0] * y0 + k[1] * y1 + k[2] * y2) * (1.0 - c)
            x0 = k[1] * y2 - k[2] * y1
            x1 = k[2] * y0 - k[0] * y2
            x2 = k[0] * y1 - k[1] * y0
            y0, y1, y2 = (y0 * c + x0 * s + k[0] * kd, y1 * c + x1 * s + k[1] * kd,
                          y2 * c + x2 * s + k[2] * kd)
        for r in range(3):
            out[i, r] = B[r, 0] * y0 + B[r, 1] * y1 + B[r, 2] * y2 + Qp[r]


def articulate(X: np.ndarray, weights: np.ndarray, Q: np.ndarray, body: np.ndarray,
               pivot: np.ndarray | None = None) -> np.ndarray:
    """Head-frame vectors ``X`` ``(V, 3)`` posed on a neck between head ``Q`` and torso
    ``body`` (module docstring) -> ``(V, 3)`` float64 camera frame, without ``t``.

    ``pivot``: ``(3,)`` head frame for positions; None (normals, or a pivot at the head
    centre) turns about the origin. Vertices with weight 1 are exactly ``X @ Q.T``.
    """
    X = np.ascontiguousarray(X, np.float64)
    Q, body = np.asarray(Q, np.float64), np.ascontiguousarray(body, np.float64)
    p = np.zeros(3) if pivot is None else np.asarray(pivot, np.float64)
    k, theta = axis_angle(body.T @ Q)
    out = X @ Q.T
    if theta == 0.0:  # B == Q: the formula gives X Q^T for every weight
        return out
    # Only the neck and torso need maths of their own: the head is Q, the torso B about p.
    _bend_neck(X, np.ascontiguousarray(weights, np.float64), p, body, k, theta, Q @ p, out)
    return out


def axis_angle(M: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit axis ``(3,)`` and angle (radians, [0, pi]) of a rotation matrix ``(3, 3)``.

    From the antisymmetric part (accurate for small angles; cv2.Rodrigues returns no
    rotation below 1e-5 rad, which would snap the torso to the head's turn there), from
    cv2.Rodrigues near a half turn, where that part vanishes. Angle 0: axis (0, 0, 1).
    """
    M = np.asarray(M, np.float64)
    v = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    s, c = float(np.linalg.norm(v)), 0.5 * (float(np.trace(M)) - 1.0)
    theta = float(np.arctan2(s, c))
    if theta > np.pi - 1e-3:
        rvec, _ = cv2.Rodrigues(M)
        theta = float(np.linalg.norm(rvec))
        return rvec.ravel() / theta, theta
    if s == 0.0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return v / s, theta
