"""ASG-LDL (ECCV 2022): three lattice heads, one per column of the pose matrix.

Head ``k`` outputs ``M + 2`` numbers: ``M`` logits over the Fibonacci lattice and the two
ASG scalars ``(lam, eta)`` of its label distribution. All three heads are one
``Linear(C, 3 (M + 2))`` whose output is cut with 2-D slices; the ``(B, 3, .)`` tensors are
assembled only at the very end (Unsqueeze + Concat on axis 1), because Debian's OpenCV 4.6
DNN mishandles 3-D Reshape / Transpose / Softmax and a Concat on axis 2 at batch > 1.

Loss: ``KL(target || softmax(logits)) + alpha * MSE(expected vector, true column)``
(``alpha = 0.2``; the released code's ``MSE + 5 KL`` up to scale). ``kl`` is the mean over
samples and heads of the per-head KL; ``mse`` the mean over samples, heads and coordinates.

The target is **not** detached: the paper learns ``lam, eta`` only through the KL, so its
gradient reaches them. That creates a degenerate direction: the KL is smallest when the
target is as flat as the prediction, and the flattest ASG is ``lam = eta = 0`` (a cosine
lobe over a hemisphere, no pose information beyond its mean). Two guards:

* ``lambda_min`` (default 1): ``lam, eta = softplus(raw) + lambda_min``, so the target is
  never wider than about 40 degrees (``sigma ~ 1 / sqrt(2 lam)`` radians);
* ``prior_weight`` (default 0.01) times a log-normal prior ``(log lam - log lam_ref)^2``
  around the initial values ``lam, eta``: scale-free and weak, it only bites when the KL
  drifts towards collapse. Set it to 0 for the paper's unregularised objective.

``target="official"`` reproduces the released code instead: ``softmax(G)`` target and
unconstrained ``lam, eta`` (the head's two extra outputs with no activation, which equals the
code's separate ``Linear(512, 6)``), no floor and no prior.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from asgpose import asg as asgf
from asgpose.lattice import DEFAULT_SIZE
from asgpose.models.backbones import build_backbone
from asgpose.models.base import PoseModel
from asgpose.models.rotations import columns_to_matrix

#: Kinds of auxiliary landmark head (``landmark_head``).
LANDMARK_HEADS = ("linear", "spatial")


class SoftArgmaxPoints(nn.Module):
    """Integral regression of ``K`` points from a feature map: a 3 x 3 and a 1 x 1 convolution
    give one heatmap per point, upsampled 2 x (bilinear), and each point is the expected cell
    centre under its heatmap's softmax. ``(B, C, H, W)`` -> ``(B, K, 2)`` normalised ``x, y``
    (``-1`` and ``1`` are the image's outer edges; a cell ``j`` of ``W`` sits at
    ``(2 j + 1) / W - 1``), so the points share the linear head's targets and loss.
    """

    def __init__(self, channels: int, points: int, width: int = 64):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(channels, width, 3, padding=1), nn.ReLU(inplace=True),
                                  nn.Conv2d(width, points, 1))

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        h = F.interpolate(self.conv(fmap), scale_factor=2, mode="bilinear", align_corners=False)
        b, k, hh, ww = h.shape
        p = F.softmax(h.reshape(b, k, hh * ww), dim=-1).reshape(b, k, hh, ww)
        xs = (2 * torch.arange(ww, dtype=h.dtype, device=h.device) + 1) / ww - 1
        ys = (2 * torch.arange(hh, dtype=h.dtype, device=h.device) + 1) / hh - 1
        return torch.stack([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=-1)


class ASGLDL(PoseModel):
    """The paper's model. See the module docstring for the loss and its guards.

    Args:
        backbone: ``resnet18`` (paper) | ``resnet50`` | ``mobilenetv3`` | ``mobilenetv3_small``
            | ``tiny``.
        input_size: side ``S`` of the square input (recorded for export and preprocessing).
        pretrained: path of a torchvision state dict for the backbone, or None.
        lattice_size: ``M``.
        target: ``"asg"`` | ``"sg"`` | ``"official"`` (see :mod:`asgpose.asg`).
        adaptive: learn ``lam, eta`` per sample (paper) or keep them fixed at ``lam, eta``.
        lam, eta: fixed values (``adaptive=False``) or initial values and prior centre
            (``adaptive=True``). For ``"sg"``, ``lam`` is the concentration ``kappa``.
        lambda_min: floor of ``lam, eta`` (ignored by ``"official"``).
        temperature: target ``p ~ G^(1/T)``; 1 is the paper's ``G / sum G``.
        alpha: weight of the MSE term.
        prior_weight: weight of the log-normal prior on ``lam, eta`` (adaptive only).
        landmarks: ``K`` > 0 adds an auxiliary head, ``Linear(C, 2 K)``, that regresses the
            face points' normalised image coordinates (``points`` ``(B, K, 2)``; see
            :func:`asgpose.datasets.batch_augment.points_to_output`). It shapes the features
            through its loss only: the export drops it and the pose does not read it.
        landmark_weight: weight of its loss, a smooth-L1 on the coordinates (``beta`` 0.02,
            about 1.3 px at 128 px), averaged over the points.
        landmark_head: ``linear`` (the pooled features, as above) or ``spatial``
            (:class:`SoftArgmaxPoints` on ``layer3``'s map; ResNet backbones only): a point
            is read where the features see it rather than from their average.
    """

    def __init__(self, backbone: str = "resnet18", input_size: int = 224,
                 pretrained: str | None = None, lattice_size: int = DEFAULT_SIZE,
                 target: str = "asg", adaptive: bool = True, lam: float = 10.0,
                 eta: float = 10.0, lambda_min: float = 1.0, temperature: float = 1.0,
                 alpha: float = 0.2, prior_weight: float = 0.01, landmarks: int = 0,
                 landmark_weight: float = 1.0, landmark_head: str = "linear"):
        super().__init__()
        if target not in asgf.TARGET_KINDS:
            raise ValueError(f"unknown target {target!r}; expected one of {asgf.TARGET_KINDS}")
        if target == "sg":
            eta = lam
        if target != "official" and (lam <= lambda_min or eta <= lambda_min):
            raise ValueError(f"lam, eta ({lam}, {eta}) must exceed lambda_min ({lambda_min})")
        if temperature <= 0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        self.config: dict[str, Any] = {
            "name": "asg", "backbone": backbone, "input_size": int(input_size),
            "pretrained": None if pretrained is None else str(pretrained),
            "lattice_size": int(lattice_size), "target": target, "adaptive": bool(adaptive),
            "lam": float(lam), "eta": float(eta), "lambda_min": float(lambda_min),
            "temperature": float(temperature), "alpha": float(alpha),
            "prior_weight": float(prior_weight),
        }
        if landmarks:
            # Only when used: configs of files without the head stay as they were.
            self.config.update(landmarks=int(landmarks), landmark_weight=float(landmark_weight))
            if landmark_head != "linear":
                self.config["landmark_head"] = str(landmark_head)
        if landmark_head not in LANDMARK_HEADS:
            raise ValueError(f"unknown landmark_head {landmark_head!r}; expected one of "
                             f"{LANDMARK_HEADS}")
        self.m = int(lattice_size)
        self.target = target
        self.adaptive = bool(adaptive)
        self.lambda_min = float(lambda_min)
        self.backbone = build_backbone(backbone, pretrained)
        self.head = nn.Linear(self.backbone.out_features, 3 * (self.m + 2))
        self.n_points = int(landmarks)
        self.spatial_points = bool(self.n_points) and landmark_head == "spatial"
        if self.spatial_points:
            if not hasattr(self.backbone, "forward_with_map"):
                raise ValueError(f"landmark_head spatial needs a ResNet backbone, not {backbone}")
            self.landmark_head = SoftArgmaxPoints(self.backbone.map_channels, self.n_points)
        else:
            self.landmark_head = (nn.Linear(self.backbone.out_features, 2 * self.n_points)
                                  if self.n_points else None)
        if isinstance(self.landmark_head, nn.Linear):
            # Zero weights: no gradient reaches a warm-started backbone until the head has
            # learnt something, so the first steps do not shake the pose features.
            nn.init.zeros_(self.landmark_head.weight)
            nn.init.zeros_(self.landmark_head.bias)
        self.register_buffer("lattice", asgf.fibonacci_lattice(self.m), persistent=False)
        self.register_buffer("fixed_params", torch.tensor([[lam, eta]], dtype=torch.float32),
                             persistent=False)
        if target != "official":
            # Start the adaptive heads at (lam, eta) rather than at softplus(0) + floor.
            with torch.no_grad():
                for k in range(3):
                    s = k * (self.m + 2) + self.m
                    self.head.bias[s] = asgf.inverse_positive(lam, self.lambda_min)
                    self.head.bias[s + 1] = asgf.inverse_positive(eta, self.lambda_min)

    def _params(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw head scalars ``(B, 2)`` -> the ``(lam, eta)`` used by the target ``(B, 2)``."""
        if not self.adaptive:
            # 1-D constant: OpenCV 4.6 cannot broadcast a (1, 2) Add at batch > 1.
            return raw * 0.0 + self.fixed_params[0]
        if self.target == "official":
            return raw
        if self.target == "sg":
            kappa = asgf.positive(raw[:, 0:1], self.lambda_min)
            return torch.cat([kappa, kappa], dim=1)
        return asgf.positive(raw, self.lambda_min)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``(B, 3, S, S)`` -> ``matrix`` ``(B, 3, 3)`` (raw expected vectors as columns),
        ``asg`` ``(B, 3, 2)``, ``logits`` and ``probs`` ``(B, 3, M)``."""
        if self.spatial_points:
            feat, fmap = self.backbone.forward_with_map(x)
        else:
            feat, fmap = self.backbone(x), None
        # The head, softmax and expectation stay float32 under bf16 autocast: the expected
        # vector is an average of 600 lattice points, which bf16 rounds to ~0.3 degrees.
        with torch.autocast(device_type=x.device.type, enabled=False):
            out = self._heads(feat.float())
            if fmap is not None:
                out["points"] = self.landmark_head(fmap.float())
            elif self.landmark_head is not None:
                out["points"] = self.landmark_head(feat.float()).view(-1, self.n_points, 2)
            return out

    def _heads(self, feat: torch.Tensor) -> dict[str, torch.Tensor]:
        out = self.head(feat)
        m = self.m
        logits, probs, vecs, params = [], [], [], []
        for k in range(3):
            s = k * (m + 2)
            lk = out[:, s:s + m]
            pk = F.softmax(lk, dim=1)
            logits.append(lk)
            probs.append(pk)
            vecs.append(pk @ self.lattice)
            params.append(self._params(out[:, s + m:s + m + 2]))
        return {
            "matrix": columns_to_matrix(vecs),
            "asg": torch.stack(params, dim=1),
            "logits": torch.stack(logits, dim=1),
            "probs": torch.stack(probs, dim=1),
        }

    def loss(self, outputs: dict[str, torch.Tensor], R_true: torch.Tensor,
             points: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """-> ``total``, ``kl``, ``mse`` (and ``prior`` when it is active, ``points`` when the
        landmark head is). ``points``: ``(B, K, 3)`` true normalised coordinates + visible
        flag (the flag is not used: hidden points have exact positions too)."""
        cfg = self.config
        R_true = R_true.to(outputs["matrix"].dtype)
        params = outputs["asg"]
        log_t = asgf.target_log_probs(self.lattice, R_true, params, self.target,
                                      cfg["temperature"])
        log_p = F.log_softmax(outputs["logits"], dim=-1)
        kl = asgf.kl_divergence(log_t, log_p).mean()
        mse = F.mse_loss(outputs["matrix"], R_true)
        total = kl + cfg["alpha"] * mse
        parts = {"kl": kl, "mse": mse}
        if self.adaptive and self.target != "official" and cfg["prior_weight"] > 0:
            prior = asgf.log_normal_prior(params, self.fixed_params[0])
            total = total + cfg["prior_weight"] * prior
            parts["prior"] = prior
        if self.landmark_head is not None:
            if points is None:
                raise ValueError("the landmark head needs the face points of the batch")
            lm = F.smooth_l1_loss(outputs["points"], points[..., :2].to(outputs["points"].dtype),
                                  beta=0.02)
            total = total + cfg["landmark_weight"] * lm
            parts["points"] = lm
        return {"total": total, **parts}
