"""Temporal smoothing of rotations per track: a One-Euro filter on the tangent space of SO(3).

Euler angles are never filtered (they wrap and lock). For each track, with state
``R_hat`` (filtered rotation) and ``w_hat`` (filtered angular speed, rad/s), a new
rotation ``R`` at time ``t`` (``dt = t - t_prev``, ``dt <= 0`` treated as ``1 / fps``):

    delta = log(R_hat^T R)                       # rotation vector, radians
    w     = |delta| / dt
    w_hat = w_hat + alpha(d_cutoff, dt) * (w - w_hat)
    fc    = min_cutoff + beta * w_hat            # Hz: more motion -> less lag
    R_hat = R_hat @ exp(alpha(fc, dt) * delta)
    alpha(f, dt) = 1 / (1 + 1 / (2 pi f dt))

The first rotation of a track is passed through. A constant input stays exactly constant
(``delta = 0``). ``docs/PIPELINE.md`` holds the same formulas for the C++ client.
"""

from __future__ import annotations

import math

import numpy as np

from asgpose.geometry import so3_exp, so3_log

MIN_CUTOFF = 1.0
BETA = 0.5
D_CUTOFF = 1.0


def alpha(cutoff_hz: float, dt: float) -> float:
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


class RotationOneEuro:
    """One-Euro filter of one rotation sequence."""

    def __init__(self, min_cutoff: float = MIN_CUTOFF, beta: float = BETA,
                 d_cutoff: float = D_CUTOFF, fps: float = 30.0) -> None:
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        self.default_dt = 1.0 / fps
        self.R: np.ndarray | None = None
        self.w = 0.0
        self.t = 0.0

    def __call__(self, R: np.ndarray, t: float) -> np.ndarray:
        R = np.asarray(R, np.float64)
        if self.R is None:
            self.R, self.t = R.copy(), t
            return self.R.copy()
        dt = t - self.t
        if not dt > 0:
            dt = self.default_dt
        self.t = t
        delta = so3_log(self.R.T @ R)
        self.w += alpha(self.d_cutoff, dt) * (float(np.linalg.norm(delta)) / dt - self.w)
        fc = self.min_cutoff + self.beta * self.w
        self.R = self.R @ so3_exp(alpha(fc, dt) * delta)
        return self.R.copy()


class TrackSmoother:
    """One :class:`RotationOneEuro` per face id; ``forget`` drops removed tracks."""

    def __init__(self, fps: float = 30.0, **params: float) -> None:
        self.fps = fps
        self.params = params
        self.filters: dict[int, RotationOneEuro] = {}

    def __call__(self, face_ids: np.ndarray, R: np.ndarray, t: float) -> np.ndarray:
        """``(K,)`` ids, ``(K, 3, 3)`` rotations at time ``t`` -> smoothed ``(K, 3, 3)``."""
        out = np.empty((len(face_ids), 3, 3))
        for k, fid in enumerate(np.asarray(face_ids).tolist()):
            f = self.filters.get(fid)
            if f is None:
                f = self.filters[fid] = RotationOneEuro(fps=self.fps, **self.params)
            out[k] = f(R[k], t)
        return out

    def forget(self, face_ids: list[int]) -> None:
        for fid in face_ids:
            self.filters.pop(fid, None)
