"""The interface every pose model implements (see ``docs/ARCHITECTURE.md``)."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


class PoseModel(nn.Module):
    """Image ``(B, 3, S, S)`` -> dict with ``"matrix"`` ``(B, 3, 3)`` (+ model-specific keys).

    ``config`` is the plain dict that recreates the model with
    ``create_model(config["name"], **rest)``.
    """

    config: dict[str, Any]

    def loss(self, outputs: dict[str, torch.Tensor],
             R_true: torch.Tensor) -> dict[str, torch.Tensor]:
        """``outputs`` of :meth:`forward`, ``R_true`` ``(B, 3, 3)`` -> dict with ``"total"``."""
        raise NotImplementedError
