"""Anisotropic spherical Gaussian label distributions on the Fibonacci lattice (torch).

The paper (Eq. 1-2) centres, for column ``k`` of the true pose matrix ``R``, an ASG

    G(v; [x, y, z], lam, eta) = max(v.z, 0) * exp(-lam (v.x)^2 - eta (v.y)^2)

with main axis ``z = R[:, k]``. The tangent axes are the two other columns of ``R``:
``x = R[:, (k + 1) % 3]`` and ``y = R[:, (k + 2) % 3]``, so head ``k``'s ``lam`` spreads
the target along column ``k + 1`` and its ``eta`` along column ``k + 2``. Any other choice of
tangent axes would leave the anisotropy undefined (the paper draws the ASG of each column
with the other two columns as its frame).

Why the target is unbiased: ``G`` is symmetric under ``v.x -> -v.x`` and ``v.y -> -v.y``, so
on the continuous sphere its expectation lies exactly on ``z``; on a 600-point lattice the
discretisation error is a fraction of a degree for moderate ``lam, eta`` (see
``tests/test_asg.py`` and ``experiments/measure_targets.py``). A Gaussian over Euler-angle bins
has no such symmetry at the ends of its range.

Target variants (``kind``):

* ``"asg"`` (default): ``p = G^(1/T) / sum G^(1/T)``, computed as a softmax of ``log G / T``
  so that sharp targets do not underflow.
* ``"sg"``: the isotropic spherical Gaussian ``exp(kappa (v.z - 1))`` (von Mises-Fisher on the
  lattice), normalised the same way; ``kappa`` is the head's first scalar. For small angles
  ``kappa ~ 2 lam`` gives the same width as an ASG with ``lam = eta``.
* ``"official"``: what the released code does, ``softmax(G)`` with raw ``G`` in ``[0, 1]``. No
  target probability can exceed ``e`` times another, so the target is nearly uniform
  (normalised entropy > 0.99 for any ``lam, eta``); kept only to reproduce that code.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from asgpose import lattice as _lattice

TARGET_KINDS = ("asg", "sg", "official")

#: ``log`` of the ``max(v.z, 0)`` factor is clamped at ``log(COS_EPS)``: points behind the
#: main axis get a negligible, finite log-weight instead of ``-inf`` (finite KL terms).
COS_EPS = 1e-12


def fibonacci_lattice(m: int = _lattice.DEFAULT_SIZE, dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """The lattice of :func:`asgpose.lattice.fibonacci_lattice` as a tensor. -> ``(m, 3)``."""
    return torch.as_tensor(_lattice.fibonacci_lattice(m), dtype=dtype, device=device)


def column_frames(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-head ASG frames from pose matrices. ``(..., 3, 3)`` -> 3 x ``(..., 3, 3)``.

    Returns ``(z, x, y)`` indexed ``[..., head, coordinate]``: ``z[..., k, :] = R[..., :, k]``,
    ``x[..., k, :] = R[..., :, (k + 1) % 3]``, ``y[..., k, :] = R[..., :, (k + 2) % 3]``.
    """
    cols = R.transpose(-1, -2)
    return cols, cols.roll(-1, dims=-2), cols.roll(-2, dims=-2)


def asg(v: torch.Tensor, z: torch.Tensor, x: torch.Tensor, y: torch.Tensor,
        lam: torch.Tensor, eta: torch.Tensor) -> torch.Tensor:
    """ASG values (Eq. 1). ``v`` ``(M, 3)``; ``z, x, y`` ``(..., 3)``; ``lam, eta`` ``(...)``.

    -> ``(..., M)``, in ``[0, 1]`` for ``lam, eta >= 0``.
    """
    return F.relu(z @ v.T) * torch.exp(-lam[..., None] * (x @ v.T) ** 2
                                       - eta[..., None] * (y @ v.T) ** 2)


def log_asg(v: torch.Tensor, z: torch.Tensor, x: torch.Tensor, y: torch.Tensor,
            lam: torch.Tensor, eta: torch.Tensor) -> torch.Tensor:
    """``log G`` of :func:`asg`, same shapes, with the cosine factor clamped at ``COS_EPS``."""
    return (torch.log((z @ v.T).clamp(min=COS_EPS))
            - lam[..., None] * (x @ v.T) ** 2 - eta[..., None] * (y @ v.T) ** 2)


def log_sg(v: torch.Tensor, z: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
    """Log of the isotropic spherical Gaussian ``exp(kappa (v.z - 1))``. -> ``(..., M)``."""
    return kappa[..., None] * (z @ v.T - 1.0)


def target_log_probs(v: torch.Tensor, R: torch.Tensor, params: torch.Tensor,
                     kind: str = "asg", temperature: float = 1.0) -> torch.Tensor:
    """Log of the label distribution of each column. Differentiable in ``params``.

    ``v`` ``(M, 3)`` lattice; ``R`` ``(B, 3, 3)`` true pose; ``params`` ``(B, 3, 2)`` the
    heads' ``(lam, eta)`` (for ``"sg"`` only ``params[..., 0]`` is used, as ``kappa``).
    -> ``(B, 3, M)`` log-probabilities (each row sums to 1 after ``exp``).
    """
    z, x, y = column_frames(R.to(v.dtype))
    lam, eta = params[..., 0], params[..., 1]
    if kind == "asg":
        return F.log_softmax(log_asg(v, z, x, y, lam, eta) / temperature, dim=-1)
    if kind == "sg":
        return F.log_softmax(log_sg(v, z, lam) / temperature, dim=-1)
    if kind == "official":
        return F.log_softmax(asg(v, z, x, y, lam, eta), dim=-1)
    raise ValueError(f"unknown target kind {kind!r}; expected one of {TARGET_KINDS}")


def expected_vectors(probs: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Expectation of the lattice under ``probs``. ``(..., M)``, ``(M, 3)`` -> ``(..., 3)``."""
    return probs @ v


def kl_divergence(log_target: torch.Tensor, log_pred: torch.Tensor) -> torch.Tensor:
    """``KL(target || pred)`` over the last axis from log-probabilities. -> ``(...)``."""
    return (log_target.exp() * (log_target - log_pred)).sum(-1)


def normalised_entropy(log_probs: torch.Tensor) -> torch.Tensor:
    """Entropy / log(M): 1 for a uniform distribution, 0 for a point mass. -> ``(...)``."""
    m = log_probs.shape[-1]
    return -(log_probs.exp() * log_probs).sum(-1) / math.log(m)


def positive(raw: torch.Tensor, floor: float) -> torch.Tensor:
    """``softplus(raw) + floor``: the constrained ``lam, eta``. Same shape as ``raw``.

    Exported as ``relu(x) + log(1 + exp(-|x|))``: OpenCV 4.6 evaluates ONNX Softplus as
    ``log(1 + exp(x))``, which overflows to ``inf`` above ``x ~ 88``.
    """
    if torch.onnx.is_in_onnx_export():
        return F.relu(raw) + torch.log(1.0 + torch.exp(-torch.abs(raw))) + floor
    return F.softplus(raw) + floor


def inverse_positive(value: float, floor: float) -> float:
    """The ``raw`` for which :func:`positive` returns ``value`` (for bias initialisation)."""
    d = value - floor
    if d <= 0:
        raise ValueError(f"initial value {value} must exceed the floor {floor}")
    return d + math.log(-math.expm1(-d))


def log_normal_prior(params: torch.Tensor, reference: torch.Tensor | float) -> torch.Tensor:
    """Mean of ``(log p - log reference)^2``: a weak pull of ``params`` towards ``reference``.

    ``reference`` broadcasts against ``params`` (e.g. ``(2,)`` for ``(B, 3, 2)``). Scale-free,
    so it resists a collapse to small ``lam, eta`` as strongly as a blow-up.
    """
    ref = torch.as_tensor(reference, dtype=params.dtype, device=params.device)
    return ((torch.log(params) - torch.log(ref)) ** 2).mean()


def euler_bin_expectation_deg(true_deg: float, sigma_deg: float,
                              bin_width_deg: float = 1.0) -> float:
    """Expectation of a 1-D Gaussian label distribution over angle bins in (-180, 180].

    The baseline the paper argues against (Euler-angle LDL, e.g. yaw bins): near the ends of
    the range the Gaussian is cut off, so its expectation is pulled towards the centre
    (true 175 deg, sigma 10 deg -> about 170 deg). Plain numbers in, degrees out.
    """

    centres = np.arange(-180.0 + bin_width_deg, 180.0 + 1e-9, bin_width_deg)
    w = np.exp(-0.5 * ((centres - true_deg) / sigma_deg) ** 2)
    return float((w * centres).sum() / w.sum())
