"""Exponential moving average of a model's weights (and BatchNorm statistics)."""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn


class WeightEma:
    """Exponential moving average of a model's state (parameters and buffers).

    ``update`` after each optimizer step: ``avg = d * avg + (1 - d) * current`` for floating
    tensors, with ``d = min(decay, (1 + n) / (10 + n))`` at update ``n`` so the first steps
    (random weights) wash out fast; integer buffers (BatchNorm's batch counter) are copied.
    ``module`` is a frozen copy holding the average, ready to evaluate or save.
    """

    def __init__(self, model: nn.Module, decay: float):
        self.decay = float(decay)
        self.updates = 0
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))
        self.updates += 1
        current = model.state_dict()
        for k, avg in self.module.state_dict().items():
            v = current[k].detach()
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(v.to(avg.dtype), alpha=1.0 - d)
            else:
                avg.copy_(v)

    def state_dict(self) -> dict[str, Any]:
        return {"updates": self.updates, "state_dict": self.module.state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.updates = int(sd["updates"])
        self.module.load_state_dict(sd["state_dict"])
