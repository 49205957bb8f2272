"""A face-points head fitted on a trained network's frozen features, and the rigid template its
points are scored against (issue 23: the confidence).

The head maps the pooled backbone features ``(N, C)`` of a crop to its 21 face points
(:data:`asgpose.face_points.AFLW21_NAMES`) in normalised crop coordinates, ``(2 x + 1) / S - 1``
per axis (x right, y down; ``[-1, 1]`` over the crop). It is fitted on renders only, with the
network frozen, so a shipped file gains the head without any change to its pose outputs. How
far a crop's points are from any view of a rigid face
(:func:`asgpose.geometry.points_residual`) is then a third unsureness score beside the column
norm and |yaw| (docs/EXPERIMENTS.md, session 22).

The head is ``K`` one-hidden-layer members (``Linear, ReLU, Linear``) of different seeds with
their points averaged, which is one network of ``K`` times the width
(:func:`merge_members`): the seed alone moves the real-face Spearman of the score by ~0.01.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MLPWeights:
    """``out = relu(f @ w1.T + b1) @ w2.T + b2`` (torch's ``(out, in)`` layout), with the
    input standardisation folded into ``w1`` and ``b1``: ``w1`` ``(H, C)``, ``b1`` ``(H,)``,
    ``w2`` ``(2 K, H)``, ``b2`` ``(2 K,)`` (float64)."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """``(N, C)`` -> ``(N, D)``."""
        h = np.maximum(np.asarray(features, np.float64) @ self.w1.T + self.b1, 0.0)
        return h @ self.w2.T + self.b2

    def points(self, features: np.ndarray) -> np.ndarray:
        """``(N, C)`` -> the points ``(N, K, 2)`` (``D = 2 K``)."""
        out = self(features)
        return out.reshape(len(out), -1, 2)


def normalised_points(points_px: np.ndarray, size: int) -> np.ndarray:
    """Pixel points ``(..., K, >= 2)`` of an ``S x S`` crop -> ``(..., K, 2)`` in ``[-1, 1]``
    (pixel centres: ``(2 x + 1) / S - 1``, the convention of the landmark head's targets)."""
    return (2.0 * np.asarray(points_px, np.float64)[..., :2] + 1.0) / size - 1.0


def mirror_points(u: np.ndarray) -> np.ndarray:
    """Normalised points ``(..., 21, 2)`` of a crop -> those of the mirrored crop: x negated,
    each point moved to its twin's index (the mirror shows the right eye where the left was)."""
    from asgpose.face_points import AFLW21_FLIP

    m = np.asarray(u, np.float64)[..., list(AFLW21_FLIP), :].copy()
    m[..., 0] *= -1.0
    return m


def fit_template(u: np.ndarray, R_view: np.ndarray, iters: int = 30) -> tuple[np.ndarray, float]:
    """The rigid shape ``X`` ``(K, 3)`` (centred) that best explains points ``u`` ``(N, K, 2)``
    as scaled orthographic views ``s_n A_n X + c_n``, where ``A_n`` are the first two rows of
    the known orientations ``R_view`` ``(N, 3, 3)`` (model -> image). Alternates the shape and
    the scales; -> ``X`` and the RMS residual (in ``u``'s units)."""
    u = np.asarray(u, np.float64)
    n, k, _ = u.shape
    A = np.asarray(R_view, np.float64)[:, :2, :]
    uc = u - u.mean(1, keepdims=True)
    s = np.full(n, float(np.sqrt((uc ** 2).sum((1, 2)).mean() / k)))
    X = np.zeros((k, 3))
    for _ in range(iters):
        # X given the scales: one 3 x 3 normal system shared by every point.
        G = np.einsum("n,nij,n,nil->jl", s, A, s, A)
        B = np.einsum("n,nij,nki->kj", s, A, uc)
        X = np.linalg.solve(G, B.T).T
        X -= X.mean(0)
        proj = np.einsum("nij,kj->nki", A, X)
        s = (proj * uc).sum((1, 2)) / np.maximum((proj ** 2).sum((1, 2)), 1e-12)
    res = uc - s[:, None, None] * np.einsum("nij,kj->nki", A, X)
    return X, float(np.sqrt((res ** 2).sum(-1).mean()))


def fit_member(features: np.ndarray, targets: np.ndarray, hidden: int, epochs: int = 40,
               seed: int = 0) -> MLPWeights:
    """One member: standardised ``features`` ``(N, C)`` -> ``targets`` ``(N, D)``, smooth-L1
    (beta 0.02, the landmark head's loss), AdamW with a one-cycle schedule; deterministic for
    a seed. Returns the weights with the standardisation folded in."""
    import torch

    torch.manual_seed(seed)
    F = np.asarray(features, np.float64)
    mu, sd = F.mean(0), F.std(0) + 1e-6
    Xt = torch.from_numpy(((F - mu) / sd).astype(np.float32))
    Yt = torch.from_numpy(np.asarray(targets, np.float32))
    net = torch.nn.Sequential(torch.nn.Linear(F.shape[1], hidden), torch.nn.ReLU(),
                              torch.nn.Linear(hidden, Yt.shape[1]))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-3)
    per_epoch = (len(Xt) + 255) // 256
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-3, total_steps=epochs * per_epoch)
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(Xt), generator=g).split(256):
            loss = torch.nn.functional.smooth_l1_loss(net(Xt[idx]), Yt[idx], beta=0.02)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    w1 = net[0].weight.detach().double().numpy()
    b1 = net[0].bias.detach().double().numpy()
    # relu(((f - mu) / sd) W1^T + b1) = relu(f (W1 / sd)^T + b1 - (W1 / sd) mu).
    w1f = w1 / sd
    return MLPWeights(w1f, b1 - w1f @ mu, net[2].weight.detach().double().numpy(),
                      net[2].bias.detach().double().numpy())


def merge_members(members: list[MLPWeights]) -> MLPWeights:
    """The mean of the members' outputs as one network: hidden layers stacked, output weights
    side by side over ``K``, output biases averaged."""
    k = len(members)
    return MLPWeights(np.concatenate([m.w1 for m in members]),
                      np.concatenate([m.b1 for m in members]),
                      np.concatenate([m.w2 for m in members], axis=1) / k,
                      np.mean([m.b2 for m in members], axis=0))


def fit_head(features: np.ndarray, features_mirrored: np.ndarray, points: np.ndarray,
             hidden: int = 512, members: int = 3, epochs: int = 40, seed: int = 0
             ) -> MLPWeights:
    """The head from crops' features ``(N, C)``, their mirrors' ``(N, C)`` and the crops'
    normalised points ``(N, 21, 2)`` (the mirrors learn :func:`mirror_points`): ``members``
    members of seeds ``seed, seed + 1, ...``, merged."""
    F = np.concatenate([features, features_mirrored])
    u = np.asarray(points, np.float64)
    Y = np.concatenate([u, mirror_points(u)]).reshape(len(F), -1)
    return merge_members([fit_member(F, Y, hidden, epochs, seed + i) for i in range(members)])
