"""ASG label distributions: values, unbiasedness (the paper's claim), sharpness, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from asgpose import asg, geometry
from asgpose import lattice as L

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def v() -> torch.Tensor:
    return asg.fibonacci_lattice(600, dtype=torch.float64)


def _rotations(n: int, seed: int = 0) -> torch.Tensor:
    return torch.as_tensor(geometry.random_rotations(n, np.random.default_rng(seed)))


def _params(n: int, lam: float, eta: float) -> torch.Tensor:
    p = torch.empty(n, 3, 2, dtype=torch.float64)
    p[..., 0], p[..., 1] = lam, eta
    return p


def _bias_deg(v: torch.Tensor, R: torch.Tensor, log_t: torch.Tensor) -> torch.Tensor:
    """Angle between each target's expected vector and its true column. -> ``(B, 3)``."""
    e = asg.expected_vectors(log_t.exp(), v).numpy()
    return torch.as_tensor(geometry.column_angles_deg(np.swapaxes(e, -1, -2), R.numpy()))


def test_torch_lattice_equals_numpy():
    np.testing.assert_allclose(asg.fibonacci_lattice(600).numpy(), L.fibonacci_lattice(600),
                               atol=1e-7)


def test_column_frames_use_the_other_columns_as_tangents():
    R = _rotations(4)
    z, x, y = asg.column_frames(R)
    for k in range(3):
        torch.testing.assert_close(z[:, k], R[:, :, k])
        torch.testing.assert_close(x[:, k], R[:, :, (k + 1) % 3])
        torch.testing.assert_close(y[:, k], R[:, :, (k + 2) % 3])


def test_asg_values_at_known_points():
    z, x, y = (torch.eye(3, dtype=torch.float64)[i] for i in (2, 0, 1))
    a = math.radians(30)
    pts = torch.tensor([[0, 0, 1.0], [math.sin(a), 0, math.cos(a)], [0, math.sin(a), math.cos(a)],
                        [1.0, 0, 0], [0, 0, -1.0]], dtype=torch.float64)
    lam, eta = torch.tensor(4.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64)
    g = asg.asg(pts, z, x, y, lam, eta)
    c, s2 = math.cos(a), math.sin(a) ** 2
    expect = [1.0, c * math.exp(-4 * s2), c * math.exp(-1 * s2), 0.0, 0.0]
    np.testing.assert_allclose(g.numpy(), expect, atol=1e-12)
    lg = asg.log_asg(pts[:3], z, x, y, lam, eta)
    np.testing.assert_allclose(lg.exp().numpy(), expect[:3], atol=1e-12)


def test_target_is_a_distribution_that_survives_very_sharp_lobes(v):
    R = _rotations(8)
    for lam in (1.0, 1e3, 1e6):  # 1e6 underflows exp(-lam d^2) in linear space
        log_t = asg.target_log_probs(v, R, _params(8, lam, lam))
        assert torch.isfinite(log_t).all()
        np.testing.assert_allclose(log_t.exp().sum(-1).numpy(), 1.0, atol=1e-9)


@pytest.mark.parametrize("lam,eta", [(5.0, 5.0), (20.0, 5.0), (50.0, 50.0)])
def test_asg_target_is_unbiased(v, lam, eta):
    """The paper's central claim, measured: E_target[v] points along the true column."""
    R = _rotations(500)
    bias = _bias_deg(v, R, asg.target_log_probs(v, R, _params(500, lam, eta)))
    print(f"ASG lam={lam} eta={eta} M=600: bias mean {bias.mean():.3f} max {bias.max():.3f} deg")
    assert bias.max() < 1.0  # measured <= 0.46 deg
    assert bias.mean() < 0.1


def test_euler_bin_target_is_biased_near_the_boundary(v):
    """Contrast: a Gaussian over yaw bins in (-180, 180] is pulled away from +-180 deg."""
    near = asg.euler_bin_expectation_deg(175.0, 10.0)
    centre = asg.euler_bin_expectation_deg(0.0, 10.0)
    R = _rotations(500)
    asg_bias = float(_bias_deg(v, R, asg.target_log_probs(v, R, _params(500, 20.0, 20.0))).max())
    print(f"Euler bins, true yaw 175, sigma 10: expectation {near:.2f} deg "
          f"(bias {near - 175:.2f}); ASG lam=eta=20 max bias {asg_bias:.3f} deg")
    assert near < 172.0  # measured 170.16
    assert abs(centre) < 1e-9
    assert asg_bias < 0.5 < 175.0 - near


def test_anisotropy_follows_the_tangent_axes(v):
    R = _rotations(50)
    t = asg.target_log_probs(v, R, _params(50, 80.0, 5.0)).exp()  # narrow along x, wide along y
    _, x, y = asg.column_frames(R)
    var_x = (t * (x @ v.T) ** 2).sum(-1)
    var_y = (t * (y @ v.T) ** 2).sum(-1)
    assert (var_y > 4 * var_x).all()


def test_sg_is_the_normalised_von_mises_fisher(v):
    R = _rotations(3)
    log_t = asg.target_log_probs(v, R, _params(3, 12.0, 999.0), kind="sg")  # eta unused
    z = R.transpose(-1, -2)
    w = torch.exp(12.0 * (z @ v.T))
    torch.testing.assert_close(log_t.exp(), w / w.sum(-1, keepdim=True))


def test_official_target_is_nearly_uniform_and_the_default_is_not(v):
    R = _rotations(100)
    for lam in (1.0, 10.0, 100.0):
        h_off = asg.normalised_entropy(asg.target_log_probs(v, R, _params(100, lam, lam),
                                                             kind="official"))
        h_def = asg.normalised_entropy(asg.target_log_probs(v, R, _params(100, lam, lam)))
        print(f"lam=eta={lam}: normalised entropy official {h_off.mean():.4f}, "
              f"default {h_def.mean():.4f}")
        assert h_off.min() > 0.99
        assert h_def.max() < 0.85  # measured 0.84 at lam = 1 (the floor), 0.22 at 100


def test_official_negative_lambda_gives_a_ring(v):
    R = _rotations(20)
    log_t = asg.target_log_probs(v, R, _params(20, -5.0, -5.0), kind="official")
    peak = v[log_t.argmax(-1)]
    off_axis = torch.rad2deg(torch.arccos((peak * R.transpose(-1, -2)).sum(-1)))
    assert (off_axis > 60).all()  # the peak is a ring ~72 deg from the true column


def test_temperature_sharpens(v):
    R = _rotations(10)
    h1 = asg.normalised_entropy(asg.target_log_probs(v, R, _params(10, 10.0, 10.0)))
    h_half = asg.normalised_entropy(asg.target_log_probs(v, R, _params(10, 10.0, 10.0),
                                                         temperature=0.5))
    assert (h_half < h1 - 0.05).all()


def test_kl_is_zero_for_equal_distributions_and_positive_otherwise(v):
    R = _rotations(4)
    log_t = asg.target_log_probs(v, R, _params(4, 10.0, 10.0))
    assert asg.kl_divergence(log_t, log_t).abs().max() < 1e-12
    log_u = torch.full_like(log_t, -math.log(600))
    kl = asg.kl_divergence(log_t, log_u)
    torch.testing.assert_close(kl, math.log(600) * (1 - asg.normalised_entropy(log_t)))


def test_kl_gradient_reaches_lambda_and_eta(v):
    R = _rotations(4)
    params = _params(4, 10.0, 3.0).requires_grad_(True)
    log_p = torch.log_softmax(torch.randn(4, 3, 600, dtype=torch.float64), -1)
    asg.kl_divergence(asg.target_log_probs(v, R, params), log_p).sum().backward()
    assert torch.isfinite(params.grad).all()
    assert (params.grad.abs() > 1e-8).all()


def test_kl_alone_pulls_lambda_down_towards_a_flat_prediction(v):
    """The degenerate direction the floor and prior guard against."""
    R = _rotations(4)
    params = _params(4, 10.0, 10.0).requires_grad_(True)
    log_u = torch.full((4, 3, 600), -math.log(600), dtype=torch.float64)
    asg.kl_divergence(asg.target_log_probs(v, R, params), log_u).sum().backward()
    assert (params.grad > 0).all()  # gradient descent lowers lam and eta


def test_positive_floor_and_inverse():
    raw = torch.tensor([-1e4, -5.0, 0.0, 3.0, 200.0])
    out = asg.positive(raw, 1.0)
    assert out[0] == 1.0 and (out >= 1.0).all() and torch.isfinite(out).all()
    for value in (1.5, 10.0, 300.0):
        r = asg.inverse_positive(value, 1.0)
        back = asg.positive(torch.tensor(r, dtype=torch.float64), 1.0).item()
        assert back == pytest.approx(value)
    with pytest.raises(ValueError):
        asg.inverse_positive(0.5, 1.0)


def test_positive_export_formula_matches_softplus(monkeypatch):
    raw = torch.linspace(-100.0, 100.0, 401)
    ref = asg.positive(raw, 2.0)
    monkeypatch.setattr(torch.onnx, "is_in_onnx_export", lambda: True)
    torch.testing.assert_close(asg.positive(raw, 2.0), ref)


def test_log_normal_prior():
    p = torch.tensor([[10.0, 5.0]], requires_grad=True)
    prior = asg.log_normal_prior(p, torch.tensor([10.0, 5.0]))
    assert prior.item() == 0.0
    q = torch.tensor([[2.0, 2.0]], requires_grad=True)
    asg.log_normal_prior(q, 10.0).backward()
    assert (q.grad < 0).all()  # descent raises lam, eta that fell below the reference


def test_unknown_kind_is_rejected(v):
    with pytest.raises(ValueError, match="unknown target kind"):
        asg.target_log_probs(v, _rotations(1), _params(1, 1.0, 1.0), kind="nope")
