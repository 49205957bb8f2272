"""Spherical Fibonacci lattice: the support of the label distributions. Plain numpy.

Torch-free on purpose: the runtime, the exporter and the C++ client's tests may rebuild the
lattice from ``M`` alone (the ONNX metadata key ``asgpose.lattice_size``) and must get the
same points as training. :func:`fibonacci_lattice` is therefore fully determined by ``M``.
"""

from __future__ import annotations

import numpy as np

#: The paper's lattice size.
DEFAULT_SIZE = 600

#: pi * (3 - sqrt(5)): the azimuth step between consecutive points.
GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))


def fibonacci_lattice(m: int = DEFAULT_SIZE) -> np.ndarray:
    """``m`` near-uniform unit vectors on the sphere. -> ``(m, 3)`` float64.

    Point ``i`` has ``z = 1 - (2 i + 1) / m`` (equal-area latitude bands, offset by half a
    band so no point sits on a pole) and azimuth ``i * GOLDEN_ANGLE``. The z coordinates
    sum to exactly 0, so a uniform distribution over the lattice has an expectation close
    to the origin.
    """
    if int(m) != m or m < 1:
        raise ValueError(f"lattice size must be a positive integer, got {m!r}")
    i = np.arange(int(m), dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / m
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * GOLDEN_ANGLE
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def nearest_neighbour_angles_deg(points: np.ndarray) -> np.ndarray:
    """Angle from each point to its nearest other point, degrees. ``(m, 3)`` -> ``(m,)``."""
    p = np.asarray(points, dtype=np.float64)
    cos = p @ p.T
    np.fill_diagonal(cos, -np.inf)
    return np.rad2deg(np.arccos(np.clip(cos.max(axis=1), -1.0, 1.0)))


def covering_angle_deg(points: np.ndarray, probes: np.ndarray) -> float:
    """Largest angle from any probe direction to its nearest lattice point, degrees.

    ``points`` ``(m, 3)``, ``probes`` ``(n, 3)`` unit vectors. The covering radius bounds
    how far a target direction can be from the closest support point.
    """
    cos = np.asarray(probes, dtype=np.float64) @ np.asarray(points, dtype=np.float64).T
    return float(np.rad2deg(np.arccos(np.clip(cos.max(axis=1), -1.0, 1.0))).max())
