"""A model's weights read back from its exported ONNX file: a warm start from what the repo holds.

The training work folder may be lost between sessions (the machine under the project
changes), but the shipped file is committed. The legacy exporter folds each BatchNorm into
the convolution before it, so the file holds ``W' = W * g / sqrt(v + eps)`` and
``b' = beta - m * g / sqrt(v + eps)`` per convolution. Read back, each convolution gets
``W'`` and its BatchNorm becomes the affine map ``x + b'`` (running mean 0, running variance
``1 - eps``, scale 1): in eval mode the model computes what the file computes. The other
initializers (the heads' linear layer) keep their parameter names.

What cannot be recovered: the BatchNorm statistics and scales themselves. Training normalises
with batch statistics, so as loaded the first training step computes another function than
the file's: a fine-tune of recipe v12's file went from synthetic MAEV 5.93 to 7.65 in its
first epoch and spent the next recovering (docs/EXPERIMENTS.md, "Session 14").
:func:`calibrate_batchnorm` rebuilds BatchNorms that a training step keeps on the file's
function: each gets its input's statistics on a batch of training images as its running
statistics and scale (``g = sqrt(v + eps)``, ``beta = m + b'``), which normalise and then
undo the normalisation, so eval mode still computes ``W' x + b'`` exactly and train mode
computes it up to the batch's own statistics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from asgpose.errors import UserError

#: ``asgpose.model_config`` metadata keys that are not model constructor arguments.
_NOT_ARGS = ("name",)


class OnnxWeightsError(UserError):
    """The ONNX file is not an asgpose export whose weights map onto its model config."""


def _conv_bn_pairs(model: nn.Module) -> list[tuple[nn.Conv2d, nn.BatchNorm2d | None]]:
    """Each convolution in forward (registration) order with the BatchNorm right after it."""
    # An auxiliary landmark head is never exported, so its convolutions have no match.
    mods = [m for name, m in model.named_modules()
            if isinstance(m, nn.Conv2d | nn.BatchNorm2d)
            and not name.startswith("landmark_head")]
    pairs = []
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv2d):
            nxt = mods[i + 1] if i + 1 < len(mods) else None
            pairs.append((m, nxt if isinstance(nxt, nn.BatchNorm2d) else None))
    return pairs


def load_onnx_weights(model: nn.Module, path: str | Path) -> nn.Module:
    """Copy the weights of the exported file ``path`` into ``model`` (same architecture), in
    place, and return it. Raises :class:`OnnxWeightsError` on any mismatch."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    try:
        graph = onnx.load(str(path)).graph
    except Exception as e:  # noqa: BLE001 - a missing, truncated or foreign file
        raise OnnxWeightsError(f"cannot read ONNX model {path}: {e}") from e
    inits = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    pairs = _conv_bn_pairs(model)
    if len(convs) != len(pairs):
        raise OnnxWeightsError(f"{path}: {len(convs)} convolutions, the model has {len(pairs)}")
    sd = model.state_dict()
    with torch.no_grad():
        for node, (conv, bn) in zip(convs, pairs, strict=True):
            w = inits.get(node.input[1])
            b = inits.get(node.input[2]) if len(node.input) > 2 else None
            if w is None or tuple(w.shape) != tuple(conv.weight.shape):
                raise OnnxWeightsError(f"{path}: convolution {node.name} does not match "
                                       f"{tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            bias = torch.zeros(conv.out_channels) if b is None else torch.from_numpy(b.copy())
            if bn is None:
                if conv.bias is None:
                    raise OnnxWeightsError(f"{path}: {node.name} has a bias the model lacks")
                conv.bias.copy_(bias)
                continue
            if conv.bias is not None:
                conv.bias.zero_()
            bn.weight.fill_(1.0)
            bn.bias.copy_(bias)
            bn.running_mean.zero_()
            # (x - 0) / sqrt((1 - eps) + eps) = x: the BatchNorm is the identity plus b'.
            bn.running_var.fill_(1.0 - bn.eps)
        for name, arr in inits.items():
            key = name[len("model."):] if name.startswith("model.") else name
            if key in sd and sd[key].dtype.is_floating_point:
                if tuple(arr.shape) != tuple(sd[key].shape):
                    raise OnnxWeightsError(f"{path}: {key} is {arr.shape}, the model's "
                                           f"{tuple(sd[key].shape)}")
                sd[key].copy_(torch.from_numpy(arr.copy()))
    return model


def _is_folded_identity(bn: nn.BatchNorm2d) -> bool:
    """A BatchNorm as :func:`load_onnx_weights` leaves it: scale 1, running mean 0, running
    variance ``1 - eps`` (the affine map ``x + b'``)."""
    return bool(torch.all(bn.weight == 1) and torch.all(bn.running_mean == 0)
                and torch.allclose(bn.running_var, torch.full_like(bn.running_var, 1 - bn.eps)))


@torch.no_grad()
def calibrate_batchnorm(model: nn.Module, x: torch.Tensor) -> int:
    """Give every folded-identity BatchNorm of ``model`` (see :func:`load_onnx_weights`) the
    statistics of its input on the batch ``x`` ``(B, 3, S, S)``, keeping what it computes.

    For an input ``y`` with per-channel mean ``m`` and variance ``v`` on the batch, and the
    folded bias ``b'``: running mean ``m``, running variance ``v``, scale ``sqrt(v + eps)``,
    bias ``m + b'``. Eval mode then computes ``(y - m) / sqrt(v + eps) * sqrt(v + eps) + m
    + b' = y + b'`` as before; train mode normalises by the batch at hand, which is the same
    on a batch like ``x``. One forward pass in eval mode, BatchNorms set in the order the
    pass reaches them, so each sees the inputs of the model as the file computes it.
    Returns how many BatchNorms were set; the model is left in eval mode.
    """
    done = []

    def pre_hook(bn: nn.BatchNorm2d, args: tuple) -> None:
        if not _is_folded_identity(bn):
            return
        y = args[0].float()
        m = y.mean(dim=(0, 2, 3))
        v = y.var(dim=(0, 2, 3), unbiased=False)
        b = bn.bias.detach().clone()
        bn.running_mean.copy_(m)
        bn.running_var.copy_(v)
        bn.weight.copy_(torch.sqrt(v + bn.eps))
        bn.bias.copy_(m + b)
        done.append(bn)

    hooks = [m.register_forward_pre_hook(pre_hook) for m in model.modules()
             if isinstance(m, nn.BatchNorm2d)]
    try:
        model.eval()
        model(x)
    finally:
        for h in hooks:
            h.remove()
    return len(done)


def model_config_from_onnx(path: str | Path) -> dict:
    """The ``asgpose.model_config`` metadata of an exported file (``name`` included)."""
    import onnx

    try:
        meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False)
                .metadata_props}
        return json.loads(meta["asgpose.model_config"])
    except Exception as e:  # noqa: BLE001
        raise OnnxWeightsError(f"{path}: no readable asgpose.model_config metadata ({e})") from e


def model_from_onnx(path: str | Path):
    """The model of an exported file, rebuilt from its metadata, with its weights (eval mode)."""
    from asgpose.models import create_model

    cfg = model_config_from_onnx(path)
    name = cfg.pop("name")
    cfg["pretrained"] = None
    model = create_model(name, **cfg)
    return load_onnx_weights(model, path).eval()
