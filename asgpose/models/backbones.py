"""Feature extractors: image ``(B, 3, S, S)`` -> feature ``(B, C)`` by global average pooling.

torchvision architectures are built with ``weights=None``: nothing is ever downloaded. ImageNet
weights come only from a user-supplied torchvision state dict (``pretrained=PATH``).
Every backbone exports with the legacy ONNX exporter (opset 17) to ops that Debian's
OpenCV 4.6 DNN reads: Conv, BatchNormalization, Relu, MaxPool, Add, GlobalAveragePool,
Flatten (and HardSigmoid / HardSwish / Resize / Mul for MobileNetV3).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops.misc import SqueezeExcitation

#: Names accepted by :func:`build_backbone`. ``mobilenetv3`` is MobileNetV3-Large: it runs in
#: real time on a laptop CPU (about 0.22 GFLOPs at 224 px, an eighth of ResNet-18's) and is the
#: more accurate of the two MobileNetV3 sizes; ``mobilenetv3_small`` is the lighter option.
#: ``resnet18_half`` is ResNet-18 at half width (32-64-128-256 channels): a quarter of the
#: parameters (2.8 M, 11 MB) and of the FLOPs. On this project's 2-core CPU a training step at
#: 128 px, batch 64, bf16 autocast ran at 114 img/s against 43 for fp32 ResNet-18
#: (scripts/bench_train_step.py, docs/EXPERIMENTS.md): what makes a CPU budget go far enough.
#: ``tiny`` is a 3-layer CNN for tests and smoke runs.
BACKBONES = ("resnet18", "resnet18_half", "resnet50", "mobilenetv3", "mobilenetv3_small", "tiny")


def resnet18_half() -> nn.Module:
    """torchvision's ResNet-18 layout (BasicBlock x [2, 2, 2, 2]) with base width 32."""
    from torchvision.models import resnet as tvr

    net = tvr.ResNet(tvr.BasicBlock, [2, 2, 2, 2])
    w = 32
    # torchvision hard-codes 64 base channels; rebuild the stem and stages narrower.
    net.inplanes = w
    net.conv1 = nn.Conv2d(3, w, kernel_size=7, stride=2, padding=3, bias=False)
    net.bn1 = nn.BatchNorm2d(w)
    net.layer1 = net._make_layer(tvr.BasicBlock, w, 2)
    net.layer2 = net._make_layer(tvr.BasicBlock, 2 * w, 2, stride=2)
    net.layer3 = net._make_layer(tvr.BasicBlock, 4 * w, 2, stride=2)
    net.layer4 = net._make_layer(tvr.BasicBlock, 8 * w, 2, stride=2)
    net.fc = nn.Linear(8 * w, 1000)
    # torchvision's init for the replaced modules (kaiming for convs, 1/0 for BN).
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    return net


class TinyBackbone(nn.Module):
    """Three stride-2 conv blocks and a global average pool. ``(B, 3, S, S)`` -> ``(B, width)``."""

    def __init__(self, width: int = 64):
        super().__init__()
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(3, w // 4, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w // 4),
            nn.ReLU(inplace=True),
            nn.Conv2d(w // 4, w // 2, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w // 2),
            nn.ReLU(inplace=True),
            nn.Conv2d(w // 2, w, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
        )
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.out_features = w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(self.pool(self.features(x)), 1)


class _ExportableSqueezeExcitation(SqueezeExcitation):
    """torchvision's SE block, with the channel scale resized to the feature map on export.

    OpenCV 4.6 DNN cannot multiply ``(B, C, H, W)`` by ``(B, C, 1, 1)`` at batch > 1; it
    multiplies same-shape tensors fine, and a nearest Resize to ``(H, W)`` is exact. Same
    parameters and state-dict keys as the torchvision block.
    """

    def forward(self, input: torch.Tensor) -> torch.Tensor:  # noqa: A002 (torchvision's name)
        scale = self._scale(input)
        if torch.onnx.is_in_onnx_export():
            with warnings.catch_warnings():
                # The map size is a constant of the exported graph (fixed input size).
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                size = (int(input.shape[2]), int(input.shape[3]))
            scale = F.interpolate(scale, size=size, mode="nearest")
        return scale * input


class _MobileNetFeatures(nn.Module):
    """torchvision MobileNetV3 without its classifier. ``(B, 3, S, S)`` -> ``(B, C)``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        for mod in net.modules():
            if type(mod) is SqueezeExcitation:
                mod.__class__ = _ExportableSqueezeExcitation
        self.features = net.features
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.out_features = int(net.classifier[0].in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(self.pool(self.features(x)), 1)


class _ResNetFeatures(nn.Module):
    """torchvision ResNet without its ``fc``. ``(B, 3, S, S)`` -> ``(B, C)``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.out_features = int(net.fc.in_features)
        net.fc = nn.Identity()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    @property
    def map_channels(self) -> int:
        """Channels of :meth:`forward_with_map`'s map (``layer3``'s output)."""
        return int(self.net.layer4[0].conv1.in_channels)

    def forward_with_map(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, S, S)`` -> the pooled features ``(B, C)``, as :meth:`forward`, and
        ``layer3``'s map ``(B, C3, S / 16, S / 16)`` (8 x 8 at 128 px: the finest map that
        still sees the whole face)."""
        n = self.net
        y = n.maxpool(n.relu(n.bn1(n.conv1(x))))
        fmap = n.layer3(n.layer2(n.layer1(y)))
        return torch.flatten(n.avgpool(n.layer4(fmap)), 1), fmap


def _load_user_weights(net: nn.Module, path: str | Path) -> None:
    """Load a torchvision state dict saved by the user (``torch.save(model.state_dict())``)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"pretrained weights not found: {p}")
    state = torch.load(p, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{p} does not hold a state dict")
    try:
        res = net.load_state_dict(state, strict=False)
    except RuntimeError as e:  # shape mismatches
        raise ValueError(f"{p} is not a state dict for this torchvision model: "
                         f"{' '.join(str(e).split())[:300]}") from e
    if res.missing_keys or res.unexpected_keys:
        raise ValueError(
            f"{p} is not a state dict for this torchvision model: {len(res.missing_keys)} "
            f"missing keys (e.g. {res.missing_keys[:2]}), {len(res.unexpected_keys)} "
            f"unexpected (e.g. {res.unexpected_keys[:2]})")


def build_backbone(name: str = "resnet18", pretrained: str | Path | None = None) -> nn.Module:
    """A feature extractor with attribute ``out_features`` (C). ``(B, 3, S, S)`` -> ``(B, C)``.

    ``pretrained``: path of a torchvision state dict of the full classification model (as
    distributed by torchvision); ``None`` leaves the random initialisation.
    """
    if name == "tiny":
        if pretrained is not None:
            raise ValueError("the tiny backbone has no pretrained weights")
        return TinyBackbone()
    if name == "resnet18_half":
        net = resnet18_half()
        if pretrained is not None:
            _load_user_weights(net, pretrained)
        return _ResNetFeatures(net)
    from torchvision import models as tvm

    builders = {
        "resnet18": tvm.resnet18,
        "resnet50": tvm.resnet50,
        "mobilenetv3": tvm.mobilenet_v3_large,
        "mobilenetv3_small": tvm.mobilenet_v3_small,
    }
    if name not in builders:
        raise ValueError(f"unknown backbone {name!r}; expected one of {BACKBONES}")
    net = builders[name](weights=None)
    if pretrained is not None:
        _load_user_weights(net, pretrained)
    if name.startswith("resnet"):
        return _ResNetFeatures(net)
    return _MobileNetFeatures(net)
