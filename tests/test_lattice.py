"""Fibonacci lattice: unit vectors, near-uniform coverage, determinism (numpy, no torch)."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose import lattice as L


def _random_unit(n: int, seed: int = 0) -> np.ndarray:
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _spacing_deg(m: int) -> float:
    """Side of a square cell of area 4 pi / m, degrees: the ideal point spacing."""
    return float(np.rad2deg(np.sqrt(4.0 * np.pi / m)))


@pytest.mark.parametrize("m", [50, 600, 2000])
def test_unit_vectors_of_the_requested_count(m):
    p = L.fibonacci_lattice(m)
    assert p.shape == (m, 3) and p.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-12)
    assert len(np.unique(p.round(9), axis=0)) == m


def test_deterministic_and_known_first_point():
    p = L.fibonacci_lattice(600)
    np.testing.assert_array_equal(p, L.fibonacci_lattice(600))
    # Point 0: z = 1 - 1/M, azimuth 0.
    z0 = 1.0 - 1.0 / 600
    np.testing.assert_allclose(p[0], [np.sqrt(1 - z0 * z0), 0.0, z0], atol=1e-15)


@pytest.mark.parametrize("m", [100, 600, 2000])
def test_near_uniform_spacing(m):
    nn = L.nearest_neighbour_angles_deg(L.fibonacci_lattice(m))
    d = _spacing_deg(m)
    # Measured at M = 600: 7.24 .. 8.22 deg against the ideal 8.29 deg.
    assert nn.min() > 0.8 * d, (nn.min(), d)
    assert nn.max() < 1.02 * d, (nn.max(), d)
    assert nn.max() / nn.min() < 1.25


def test_random_points_fail_the_same_spacing_bound():
    # The bound above is discriminating: 600 random directions clump and leave holes.
    nn = L.nearest_neighbour_angles_deg(_random_unit(600, seed=1))
    assert nn.min() < 0.3 * _spacing_deg(600)


def test_every_direction_is_close_to_a_lattice_point():
    m = 600
    cover = L.covering_angle_deg(L.fibonacci_lattice(m), _random_unit(20000))
    assert cover < 0.8 * _spacing_deg(m), cover  # measured 6.15 deg


def test_equal_area_bands():
    p = L.fibonacci_lattice(600)
    counts, _ = np.histogram(p[:, 2], bins=10, range=(-1.0, 1.0))
    np.testing.assert_array_equal(counts, 60)
    assert abs(p[:, 2].sum()) < 1e-9
    assert np.linalg.norm(p.mean(axis=0)) < 0.02


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_bad_size_is_rejected(bad):
    with pytest.raises(ValueError, match="lattice size"):
        L.fibonacci_lattice(bad)
