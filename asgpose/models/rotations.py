"""Rotation parametrisations in torch for the regression ablations.

Same conventions as :mod:`asgpose.geometry` (``R = Rz(roll) Ry(yaw) Rx(pitch)``, quaternions
``(w, x, y, z)``). The ``*_to_matrix`` functions are written with 2-D ``(B, 1)`` slices and
build the ``(B, 3, 3)`` result column by column, so they export to ONNX ops that Debian's
OpenCV 4.6 reads at any batch size (no 3-D Reshape, no Div with broadcasting, no ReduceL2).
"""

from __future__ import annotations

import torch


def _columns(c0: list[torch.Tensor], c1: list[torch.Tensor],
             c2: list[torch.Tensor]) -> torch.Tensor:
    """Three columns of three ``(B, 1)`` entries each -> ``(B, 3, 3)``.

    Assembled row by row (Concat on axis 1, then Unsqueeze + Concat on axis 1): OpenCV 4.6
    DNN concatenates on the wrong axis for a stack on axis 2 at batch > 1.
    """
    return torch.stack([torch.cat([c0[i], c1[i], c2[i]], 1) for i in range(3)], dim=1)


def columns_to_matrix(cols: list[torch.Tensor]) -> torch.Tensor:
    """Three ``(B, 3)`` column vectors -> ``(B, 3, 3)`` with those columns, ONNX-safe."""
    return _columns(*[[c[:, i:i + 1] for i in range(3)] for c in cols])


def euler_to_matrix(a: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` (pitch, yaw, roll) radians -> ``(B, 3, 3)``."""
    cp, sp = torch.cos(a[:, 0:1]), torch.sin(a[:, 0:1])
    cy, sy = torch.cos(a[:, 1:2]), torch.sin(a[:, 1:2])
    cr, sr = torch.cos(a[:, 2:3]), torch.sin(a[:, 2:3])
    return _columns(
        [cr * cy, sr * cy, -sy],
        [cr * sy * sp - sr * cp, sr * sy * sp + cr * cp, cy * sp],
        [cr * sy * cp + sr * sp, sr * sy * cp - cr * sp, cy * cp],
    )


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 3)`` (pitch, yaw, roll), yaw in [-pi/2, pi/2]."""
    sy = torch.sqrt(R[..., 2, 1] ** 2 + R[..., 2, 2] ** 2)
    pitch = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    yaw = torch.atan2(-R[..., 2, 0], sy)
    roll = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack([pitch, yaw, roll], dim=-1)


def unit_components(q: torch.Tensor, eps: float = 1e-12) -> list[torch.Tensor]:
    """Rows of ``q`` scaled to unit norm, as ``D`` columns ``(B, 1)``. ``(B, D)`` -> list.

    No ReduceL2 (OpenCV 4.6 fails at batch > 1), no opset-13 ReduceSum (it cannot import
    it) and no ``(B, D) * (B, 1)`` broadcast (it rejects it): only same-shape 2-D ops.
    """
    parts = [q[:, i:i + 1] for i in range(q.shape[1])]
    n2 = parts[0] * parts[0]
    for p in parts[1:]:
        n2 = n2 + p * p
    inv = torch.pow(n2 + eps, -0.5)
    return [p * inv for p in parts]


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` quaternion (w, x, y, z), any norm (it is normalised) -> ``(B, 3, 3)``."""
    w, x, y, z = unit_components(q)
    return _columns(
        [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)],
        [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
        [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)],
    )


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` rotation -> ``(B, 4)`` unit quaternion with ``w >= 0`` (Shepperd)."""
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    diag = torch.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22,
                        1 - r00 + r11 - r22, 1 - r00 - r11 + r22], dim=1)
    a = R[:, 2, 1] - R[:, 1, 2]
    b = R[:, 0, 2] - R[:, 2, 0]
    c = R[:, 1, 0] - R[:, 0, 1]
    d = R[:, 0, 1] + R[:, 1, 0]
    e = R[:, 0, 2] + R[:, 2, 0]
    f = R[:, 1, 2] + R[:, 2, 1]
    # Each row is 4 q_i * q for the candidate i; the largest diagonal term divides best.
    cand = torch.stack([
        torch.stack([diag[:, 0], a, b, c], 1),
        torch.stack([a, diag[:, 1], d, e], 1),
        torch.stack([b, d, diag[:, 2], f], 1),
        torch.stack([c, e, f, diag[:, 3]], 1),
    ], dim=1)
    best = diag.argmax(1)
    q = cand[torch.arange(len(R)), best]
    q = q / q.norm(dim=1, keepdim=True)
    return torch.where(q[:, :1] < 0, -q, q)


def axis_angle_to_matrix(w: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``(B, 3)`` rotation vector (axis * angle) -> ``(B, 3, 3)`` (Rodrigues)."""
    x, y, z = w[:, 0:1], w[:, 1:2], w[:, 2:3]
    xx, yy, zz = x * x, y * y, z * z
    theta = torch.sqrt(xx + yy + zz + eps)
    inv = torch.pow(theta, -1.0)
    a = torch.sin(theta) * inv
    h = torch.sin(0.5 * theta) * inv
    b = 2.0 * h * h  # (1 - cos t) / t^2, without the cancellation near t = 0
    return _columns(
        [1 - b * (yy + zz), a * z + b * x * y, b * x * z - a * y],
        [b * x * y - a * z, 1 - b * (xx + zz), a * x + b * y * z],
        [a * y + b * x * z, b * y * z - a * x, 1 - b * (xx + yy)],
    )


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` -> ``(B, 3)`` rotation vector with angle in [0, pi]."""
    q = matrix_to_quaternion(R)
    n = q[:, 1:].norm(dim=1, keepdim=True)
    angle = 2.0 * torch.atan2(n, q[:, :1])
    return q[:, 1:] * (angle / n.clamp(min=1e-12))


def special_procrustes(M: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (SVD with the det +1 correction). ``(..., 3, 3)`` -> ``(..., 3, 3)``."""
    U, _, Vh = torch.linalg.svd(M)
    d = torch.sign(torch.linalg.det(U @ Vh))
    d = torch.where(d == 0, torch.ones_like(d), d)
    U = torch.cat([U[..., :2], U[..., 2:] * d[..., None, None]], dim=-1)
    return U @ Vh
