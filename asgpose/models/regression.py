"""Direct-regression ablations of the paper: Euler angles, quaternion, Lie algebra
(rotation vector) and rotation matrix (9D + SVD projection).

Each regresses its own parametrisation with an MSE loss on that parametrisation (the
ablation's point is the representation, so no shared loss), and returns ``"matrix"`` as a
proper rotation so evaluation and export treat every model alike.

The 9D model projects with an SVD, which ONNX has no op for. While exporting it returns the
raw 3x3 instead: the runtime applies ``geometry.nearest_rotation`` to every ``matrix``
output, which is the same projection.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from asgpose.models import rotations as rot
from asgpose.models.backbones import build_backbone
from asgpose.models.base import PoseModel

#: name -> number of regressed values.
DIMS = {"euler": 3, "quaternion": 4, "lie": 3, "matrix": 9}


class RegressionModel(PoseModel):
    """Backbone + ``Linear(C, d)`` for one rotation parametrisation.

    Outputs: ``"matrix"`` ``(B, 3, 3)`` rotation and ``"raw"`` ``(B, d)``.
    """

    def __init__(self, name: str, backbone: str = "resnet18", input_size: int = 224,
                 pretrained: str | None = None):
        super().__init__()
        if name not in DIMS:
            raise ValueError(f"unknown regression model {name!r}; expected one of {list(DIMS)}")
        self.kind = name
        self.config: dict[str, Any] = {
            "name": name, "backbone": backbone, "input_size": int(input_size),
            "pretrained": None if pretrained is None else str(pretrained),
        }
        self.backbone = build_backbone(backbone, pretrained)
        self.head = nn.Linear(self.backbone.out_features, DIMS[name])
        with torch.no_grad():
            # Start at the identity (a frontal face) instead of a random rotation.
            self.head.weight.mul_(0.01)
            self.head.bias.zero_()
            if name == "quaternion":
                self.head.bias[0] = 1.0
            elif name == "matrix":
                self.head.bias.copy_(torch.eye(3).T.reshape(9))

    def _matrix(self, raw: torch.Tensor) -> torch.Tensor:
        if self.kind == "euler":
            return rot.euler_to_matrix(raw)
        if self.kind == "quaternion":
            return rot.quaternion_to_matrix(raw)
        if self.kind == "lie":
            return rot.axis_angle_to_matrix(raw)
        # raw holds the three columns one after another: 2-D slices, no 3-D reshape.
        M = rot.columns_to_matrix([raw[:, 3 * k:3 * k + 3] for k in range(3)])
        if torch.onnx.is_in_onnx_export():
            return M
        return rot.special_procrustes(M)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        raw = self.head(self.backbone(x))
        return {"matrix": self._matrix(raw), "raw": raw}

    def loss(self, outputs: dict[str, torch.Tensor],
             R_true: torch.Tensor) -> dict[str, torch.Tensor]:
        """-> ``total`` = ``mse`` of the parametrisation."""
        raw = outputs["raw"]
        R_true = R_true.to(raw.dtype)
        if self.kind == "euler":
            mse = F.mse_loss(raw, rot.matrix_to_euler(R_true))
        elif self.kind == "quaternion":
            q = rot.matrix_to_quaternion(R_true)
            # q and -q are the same rotation: score the closer sign.
            mse = torch.minimum(((raw - q) ** 2).mean(1), ((raw + q) ** 2).mean(1)).mean()
        elif self.kind == "lie":
            mse = F.mse_loss(raw, rot.matrix_to_axis_angle(R_true))
        else:
            mse = F.mse_loss(raw, R_true.transpose(1, 2).reshape(len(raw), 9))
        return {"total": mse, "mse": mse}
