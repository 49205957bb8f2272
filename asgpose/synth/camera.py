"""Cameras, projection and the apparent-pose label of the synthetic renderer.

Camera frame: OpenCV (x right, y down, z forward). A head with pose matrix ``R`` (project
convention, ``asgpose.geometry``) is placed as ``X_cam = Q @ X_head + t`` with
``Q = geometry.to_camera_orientation(R)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from asgpose import geometry
from asgpose.crop import crop_affine


@dataclass(frozen=True)
class Camera:
    """Intrinsics of a ``width`` x ``height`` image.

    Perspective: ``u = fx X / Z + cx``. Orthographic (``ortho``): ``u = fx X + cx`` with ``fx``
    in pixels per metre. Pixel centres are at integer coordinates (OpenCV convention).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    ortho: bool = False

    def project(self, X: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-frame points -> ``(..., 2)`` pixels."""
        X = np.asarray(X, dtype=np.float64)
        if self.ortho:
            x, y = X[..., 0], X[..., 1]
        else:
            z = X[..., 2]
            x, y = X[..., 0] / z, X[..., 1] / z
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=-1)

    def crop(self, box: np.ndarray, size: int) -> Camera:
        """The camera whose image is ``crop.crop(image, box, size)`` of this camera's image.

        ``crop.crop`` maps pixel p to ``A p`` (A = ``crop_affine``); applying A to the intrinsics
        gives the same picture without rendering the full frame.
        """
        A = crop_affine(box, size)
        return Camera(fx=self.fx * A[0, 0], fy=self.fy * A[1, 1],
                      cx=self.cx * A[0, 0] + A[0, 2], cy=self.cy * A[1, 1] + A[1, 2],
                      width=int(size), height=int(size), ortho=self.ortho)

    def scaled(self, s: int) -> Camera:
        """The same view at ``s`` times the resolution (supersampling).

        Pixel centres: p_big = s p + (s - 1) / 2, so that an s x s box filter maps back exactly.
        """
        off = (s - 1) / 2.0
        return replace(self, fx=self.fx * s, fy=self.fy * s, cx=self.cx * s + off,
                       cy=self.cy * s + off, width=self.width * s, height=self.height * s)

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def perspective_camera(width: int, height: int, fov_deg: float = 40.0) -> Camera:
    """Pinhole camera with horizontal field of view ``fov_deg`` and a centred principal point."""
    f = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2.0)
    return Camera(fx=float(f), fy=float(f), cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
                  width=int(width), height=int(height))


def orthographic_camera(width: int, height: int, pixels_per_metre: float) -> Camera:
    """Orthographic camera looking down +z, centred."""
    return Camera(fx=float(pixels_per_metre), fy=float(pixels_per_metre), cx=(width - 1) / 2.0,
                  cy=(height - 1) / 2.0, width=int(width), height=int(height), ortho=True)


def ray_rotation(t: np.ndarray) -> np.ndarray:
    """Minimal rotation taking the optical axis ``(0, 0, 1)`` onto the ray ``t / |t|``. -> (3, 3).

    Rodrigues about ``z x d``; no twist about the ray, so the virtual camera that looks at the
    head keeps the image's "up" as well as a rotation can.
    """
    d = np.asarray(t, dtype=np.float64)
    d = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s, c = np.linalg.norm(axis), float(d[2])
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * Kx + (1.0 - c) * (Kx @ Kx)


def apparent_pose(Q: np.ndarray, head_center_cam: np.ndarray, ortho: bool = False) -> np.ndarray:
    """The pose label of what the crop shows: ``from_camera_orientation(Q_ray^T Q)``. -> (3, 3).

    A head off the optical axis is seen obliquely: a crop around it looks like the view of a
    camera turned (by ``Q_ray``, :func:`ray_rotation`) to look at the head centre. Orthographic
    cameras have parallel rays: the label is the camera-frame pose.
    """
    Q = np.asarray(Q, dtype=np.float64)
    if ortho:
        return geometry.from_camera_orientation(Q)
    return geometry.from_camera_orientation(ray_rotation(head_center_cam).T @ Q)
