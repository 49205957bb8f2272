"""Measure the training targets of the ASG-LDL variants (no training, no data).

For random rotations and a grid of (lam, eta), prints per target variant:
the normalised entropy of the target over the lattice (1 = uniform), the angle between the
target's expected vector and the true column (the bias; mean, 99th percentile, max) and the
length of that expected vector. A second table gives the Euler-bin baseline's bias.

    .venv/bin/python experiments/measure_targets.py [--n 2000] [--m 600] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from asgpose import asg, geometry

GRID = [(1.0, 1.0), (5.0, 5.0), (10.0, 10.0), (20.0, 5.0), (20.0, 20.0), (50.0, 10.0),
        (50.0, 50.0), (100.0, 100.0), (200.0, 200.0)]
#: The released code leaves lam, eta unconstrained; negative values give ring targets.
OFFICIAL_EXTRA = [(-5.0, -5.0)]


def measure(v: torch.Tensor, R: torch.Tensor, kind: str, lam: float, eta: float
            ) -> dict[str, float]:
    params = torch.empty(len(R), 3, 2, dtype=v.dtype)
    params[..., 0], params[..., 1] = lam, eta
    log_t = asg.target_log_probs(v, R, params, kind)
    e = asg.expected_vectors(log_t.exp(), v)
    z = R.transpose(-1, -2)
    cos = (e * z).sum(-1) / e.norm(dim=-1).clamp(min=1e-300)
    ang = torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))
    return {
        "entropy": float(asg.normalised_entropy(log_t).mean()),
        "ang_mean": float(ang.mean()), "ang_p99": float(ang.quantile(0.99)),
        "ang_max": float(ang.max()), "norm": float(e.norm(dim=-1).mean()),
        "peak_deg": float(torch.rad2deg(torch.arccos(
            (v[log_t.argmax(-1)] * z).sum(-1).clamp(-1, 1))).mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="random rotations")
    ap.add_argument("--m", type=int, default=600, help="lattice size")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    v = asg.fibonacci_lattice(a.m, dtype=torch.float64)
    R = torch.as_tensor(geometry.random_rotations(a.n, np.random.default_rng(a.seed)))
    print(f"{a.n} random rotations x 3 columns, M = {a.m}")
    print("variant  = asg: G / sum G (default); sg: exp(lam (v.z - 1)) normalised;"
          " official: softmax(G)")
    print("entropy  = target entropy / log M;  angle = angle(E_target[v], true column), deg;"
          "  |E v| = length of E_target[v];  peak = angle of the most probable point, deg\n")
    head = (f"{'variant':9s}{'lam':>7s}{'eta':>7s}{'entropy':>9s}{'angle mean':>12s}"
            f"{'p99':>8s}{'max':>8s}{'|E v|':>8s}{'peak':>7s}")
    print(head)
    print("-" * len(head))
    for kind in ("asg", "sg", "official"):
        grid = GRID + (OFFICIAL_EXTRA if kind == "official" else [])
        for lam, eta in grid:
            if kind == "sg" and lam != eta:
                continue
            r = measure(v, R, kind, lam, eta)
            print(f"{kind:9s}{lam:7.0f}{eta:7.0f}{r['entropy']:9.4f}{r['ang_mean']:12.3f}"
                  f"{r['ang_p99']:8.3f}{r['ang_max']:8.3f}{r['norm']:8.3f}{r['peak_deg']:7.1f}")
        print()
    print("Euler-bin baseline: Gaussian label over 1-degree yaw bins in (-180, 180]")
    print(f"{'true yaw':>9s}{'sigma':>7s}{'expectation':>13s}{'bias':>8s}")
    for sigma in (5.0, 10.0):
        for t in (0.0, 90.0, 150.0, 170.0, 175.0, 179.0):
            e = asg.euler_bin_expectation_deg(t, sigma)
            print(f"{t:9.0f}{sigma:7.0f}{e:13.2f}{e - t:8.2f}")


if __name__ == "__main__":
    main()
