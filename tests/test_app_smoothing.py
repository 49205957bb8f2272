"""Rotation smoothing: identity on constant input, less jitter on noisy input, per track."""

from __future__ import annotations

import numpy as np
from asgapp.smoothing import RotationOneEuro, TrackSmoother

from asgpose import geometry as g
from asgpose.geometry import so3_exp, so3_log


def test_log_exp_roundtrip():
    rng = np.random.default_rng(0)
    for R in g.random_rotations(50, rng):
        assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-9)
    w = np.array([0.0, 0.0, np.pi - 1e-6])
    assert np.allclose(so3_log(so3_exp(w)), w, atol=1e-5)
    assert np.allclose(so3_log(np.eye(3)), 0)


def test_constant_rotation_is_unchanged():
    R = g.euler_deg_to_matrix([10.0, -35.0, 5.0])
    f = RotationOneEuro(fps=30)
    for k in range(60):
        out = f(R, k / 30)
        assert np.allclose(out, R, atol=1e-12)


def test_noisy_constant_rotation_gets_less_jitter():
    rng = np.random.default_rng(1)
    R = g.euler_deg_to_matrix([10.0, -35.0, 5.0])
    f = RotationOneEuro(fps=30)
    raw, smooth = [], []
    for k in range(300):
        noisy = R @ so3_exp(rng.normal(scale=np.deg2rad(3.0), size=3))
        raw.append(g.geodesic_deg(noisy, R))
        smooth.append(g.geodesic_deg(f(noisy, k / 30), R))
    raw, smooth = np.array(raw[30:]), np.array(smooth[30:])
    assert smooth.mean() < 0.5 * raw.mean()
    # The output stays a rotation.
    out = f(R, 10.0)
    assert np.allclose(out.T @ out, np.eye(3), atol=1e-9) and np.linalg.det(out) > 0


def test_motion_is_followed():
    # A steady 60 deg/s turn: the filter lags but keeps up (One-Euro's speed term).
    f = RotationOneEuro(fps=30)
    for k in range(90):
        out = f(g.euler_deg_to_matrix([0.0, 2.0 * k, 0.0]), k / 30)
    assert g.geodesic_deg(out, g.euler_deg_to_matrix([0.0, 178.0, 0.0])) < 10.0


def test_tracks_are_independent_and_forgotten():
    s = TrackSmoother(fps=30)
    A, B = g.euler_deg_to_matrix([0, 20, 0]), g.euler_deg_to_matrix([0, -20, 0])
    s(np.array([1, 2]), np.stack([A, B]), 0.0)
    out = s(np.array([1, 2]), np.stack([A, B]), 1 / 30)
    assert np.allclose(out[0], A) and np.allclose(out[1], B)
    s.forget([1])
    # A new track 1 starts from its first rotation, not from A.
    assert np.allclose(s(np.array([1]), B[None], 2 / 30)[0], B)
