"""Checkpoint -> ONNX per the contract of ``docs/ARCHITECTURE.md``.

Input ``input`` ``(B, 3, S, S)``; outputs ``matrix`` ``(B, 3, 3)`` (columns: raw expected
left / down / front vectors), ``asg`` ``(B, 3, 2)`` (lambda, eta per head; ASG models only),
optionally ``probs`` ``(B, 3, M)``. Legacy TorchScript exporter (``dynamo=False``), opset 17,
dynamic batch, preprocessing and provenance in ``metadata_props``.

Debian's OpenCV 4.6 DNN (the C++ client) is the narrowest consumer. Seen here: in a probe
graph (ResNet-18, a 20-point head), ``Unsqueeze(axis=2) + Concat(axis=2)`` (what
``torch.stack(cols, dim=2)`` exports to) returned wrong numbers at batch 2, while Slice,
Softmax, MatMul and ``Unsqueeze(1) + Concat(1)`` were always exact. So for ASG-LDL models the
traced graph is :class:`AsgExportHead`, which assembles ``matrix`` row by row (``stack(dim=1)``
of rows made of 2-D slices) and is checked equal to ``model.forward`` before export. The
exporter also shares equal constants (e.g. zero biases) through ``Identity`` nodes, which
OpenCV 4.6 cannot parse; :func:`inline_identity_initializers` replaces them by copies.
MobileNetV3 backbones run in OpenCV 4.6 at batch 1 only: its squeeze-excitation ``Mul``
(``(B,C,1,1) * (B,C,H,W)``) fails at batch > 1 with a dynamic batch.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

# Re-exported for the callers of before: their home is asgexport.onnx_meta (torch-free).
from asgexport.onnx_meta import read_metadata as read_metadata
from asgexport.onnx_meta import save_model_atomic as save_model_atomic
from asgexport.onnx_meta import set_metadata as set_metadata
from torch import nn

from asgpose.errors import UserError

OPSET = 17
OUTPUTS_DOC = {
    "matrix": "(B,3,3) columns = raw expected left, down, front vectors; "
              "R = nearest_rotation(matrix); confidence from the mean column norm "
              "(docs/PIPELINE.md section 4)",
    "asg": "(B,3,2) ASG (lambda, eta) per column head",
    "probs": "(B,3,M) softmax over the Fibonacci lattice (asgpose.lattice, M points) per head",
}


class ExportError(UserError):
    """The model cannot be exported as asked (reported as one line by the CLI)."""


class AsgExportHead(nn.Module):
    """ASG-LDL forward with only ops Debian OpenCV 4.6 runs exactly at any batch size.

    ``(B, 3, S, S)`` -> ``matrix`` ``(B, 3, 3)``, ``asg`` ``(B, 3, 2)`` [, ``probs`` ``(B, 3, M)``].
    Same numbers as ``model.forward`` (checked in :func:`export_onnx`).
    """

    def __init__(self, model: nn.Module, with_probs: bool = False, temperature: float = 1.0):
        super().__init__()
        self.model, self.with_probs = model, with_probs
        # Decode temperature: softmax(logits / T). T = 1 is the paper's expectation and adds
        # no node; T < 1 moves the expected vector toward the distribution's mode.
        self.inv_temperature = None if temperature == 1.0 else 1.0 / float(temperature)

    def forward(self, x: torch.Tensor):
        m = self.model
        n = int(m.m)
        out = m.head(m.backbone(x))
        vecs, params, probs = [], [], []
        for k in range(3):
            s = k * (n + 2)
            lk = out[:, s:s + n]
            if self.inv_temperature is not None:
                lk = lk * self.inv_temperature
            pk = F.softmax(lk, dim=1)
            probs.append(pk)
            vecs.append(pk @ m.lattice)
            params.append(m._params(out[:, s + n:s + n + 2]))
        # Row i of the matrix is (v0[i], v1[i], v2[i]): built from 2-D slices, then stacked on
        # axis 1 (stacking columns on axis 2 is what OpenCV 4.6 gets wrong).
        rows = [torch.cat([v[:, i:i + 1] for v in vecs], dim=1) for i in range(3)]
        res = [torch.stack(rows, dim=1), torch.stack(params, dim=1)]
        if self.with_probs:
            res.append(torch.stack(probs, dim=1))
        return tuple(res)


class PassThroughHead(nn.Module):
    """Any :class:`asgpose.models.PoseModel`: its own ``matrix`` (and ``asg`` / ``probs``)."""

    def __init__(self, model: nn.Module, names: tuple[str, ...]):
        super().__init__()
        self.model, self.names = model, names

    def forward(self, x: torch.Tensor):
        out = self.model(x)
        return tuple(out[k] for k in self.names)


def tempered_outputs(logits: torch.Tensor, lattice: torch.Tensor, temperature: float,
                     ) -> dict[str, torch.Tensor]:
    """``logits`` ``(B, 3, M)`` decoded at ``temperature``: ``probs`` ``(B, 3, M)`` =
    softmax(logits / T) and ``matrix`` ``(B, 3, 3)`` whose columns are the expected vectors."""
    probs = F.softmax(logits / float(temperature), dim=-1)
    return {"probs": probs, "matrix": (probs @ lattice).transpose(1, 2)}


def at_temperature(outputs: dict[str, torch.Tensor], model: nn.Module,
                   temperature: float) -> dict[str, torch.Tensor]:
    """``model``'s ``forward`` outputs with ``probs`` and ``matrix`` as a file exported at
    ``temperature`` gives them (unchanged at T = 1, also for models without a lattice): the
    reference of the export checks."""
    if temperature == 1.0:
        return outputs
    return {**outputs, **tempered_outputs(outputs["logits"], model.lattice, temperature)}


def _is_asg(model: nn.Module) -> bool:
    return all(hasattr(model, a) for a in ("backbone", "head", "lattice", "m", "_params"))


def export_head(model: nn.Module, with_probs: bool = False, temperature: float = 1.0,
                ) -> tuple[nn.Module, tuple[str, ...]]:
    """The module to trace and its output names.

    ASG-LDL models get :class:`AsgExportHead`; any other model exports its own forward with
    the contract's outputs it has (``matrix``, then ``asg`` and ``probs`` when present).
    ``temperature`` != 1 needs an ASG-LDL model (a lattice distribution to sharpen).
    """
    if not temperature > 0:
        raise ExportError(f"--temperature must be > 0, got {temperature}")
    size = int(model.config["input_size"])
    with torch.no_grad():
        keys = set(model(torch.zeros(1, 3, size, size)))
    if with_probs and "probs" not in keys:
        raise ExportError("--probs needs an ASG model (this one has no lattice distribution)")
    if "matrix" not in keys:
        raise ExportError(f"the model has no 'matrix' output (outputs: {sorted(keys)})")
    if _is_asg(model):
        names = ("matrix", "asg", "probs") if with_probs else ("matrix", "asg")
        return AsgExportHead(model, with_probs, temperature), names
    if temperature != 1.0:
        raise ExportError("--temperature needs an ASG model (this one has no lattice "
                          "distribution)")
    names = tuple(k for k in ("matrix", "asg", "probs")
                  if k in keys and (k != "probs" or with_probs))
    return PassThroughHead(model, names), names


def inline_identity_initializers(proto) -> int:
    """Replace ``Identity(initializer)`` nodes by a copy of the initializer. -> count removed."""
    import onnx

    g = proto.graph
    inits = {t.name: t for t in g.initializer}
    outputs = {o.name for o in g.output}
    keep, removed = [], 0
    for node in g.node:
        if node.op_type == "Identity" and node.input[0] in inits and node.output[0] not in outputs:
            t = onnx.TensorProto()
            t.CopyFrom(inits[node.input[0]])
            t.name = node.output[0]
            g.initializer.append(t)
            removed += 1
        else:
            keep.append(node)
    del g.node[:]
    g.node.extend(keep)
    return removed


def model_metadata(model: nn.Module, names: tuple[str, ...], data_license: str = "unknown",
                   extra: dict[str, str] | None = None) -> dict[str, str]:
    """``metadata_props`` of an exported model (all values strings)."""
    import asgpose
    from asgpose import preprocess

    cfg = dict(model.config)
    # The file holds no landmark head (the export drops it): its config must not ask for one.
    cfg.pop("landmarks", None)
    cfg.pop("landmark_weight", None)
    cfg.pop("landmark_head", None)
    meta = preprocess.metadata(int(cfg["input_size"]))
    name = str(cfg.get("name", "unknown"))
    if cfg.get("backbone"):
        name = f"{name}-{cfg['backbone']}"
    meta.update({
        "asgpose.lattice_size": str(int(cfg["lattice_size"])) if "lattice_size" in cfg else "0",
        "asgpose.version": asgpose.__version__,
        "asgpose.model_name": name,
        "asgpose.data_license": str(data_license),
        "asgpose.outputs": "; ".join(f"{k}: {OUTPUTS_DOC[k]}" for k in names),
        "asgpose.model_config": json.dumps(cfg, sort_keys=True),
    })
    if extra:
        meta.update({k: str(v) for k, v in extra.items()})
    return meta


def _load_model(checkpoint_or_model: Any) -> nn.Module:
    if isinstance(checkpoint_or_model, nn.Module):
        return checkpoint_or_model
    from asgpose.models import load_checkpoint

    p = Path(checkpoint_or_model)
    if not p.is_file():
        raise ExportError(f"checkpoint not found: {p}")
    try:
        model, _ = load_checkpoint(p)
    except Exception as e:  # noqa: BLE001 - corrupt / foreign files raise many types
        raise ExportError(f"cannot load checkpoint {p}: {' '.join(str(e).split())[:300]}") from e
    return model


def export_onnx(checkpoint_or_model: Any, out_path: str | Path, opset: int = OPSET,
                with_probs: bool = False, data_license: str = "unknown",
                extra_metadata: dict[str, str] | None = None, temperature: float = 1.0,
                flip_average: bool = False) -> Path:
    """Export a checkpoint path or a ``PoseModel`` to ``out_path`` (written atomically).

    The traced head is checked against ``model.forward`` (1e-5) before it is written; with
    ``temperature`` T != 1, against the model's logits decoded as ``softmax(logits / T)``.
    ``temperature`` and ``flip_average`` (the runtimes' default for test-time flip
    averaging) are recorded as ``asgpose.decode_temperature`` and ``asgpose.flip_average``.
    """
    import onnx

    model = _load_model(checkpoint_or_model).float().eval()
    model = model.to("cpu", memory_format=torch.contiguous_format)
    # A new wrapper module is in training mode, and the exporter restores the traced module's
    # mode afterwards: without eval() here it would leave the caller's model in train mode.
    head, names = export_head(model, with_probs, temperature)
    head.eval()
    size = int(model.config["input_size"])
    x = torch.linspace(-2.0, 2.0, 2 * 3 * size * size).reshape(2, 3, size, size)
    with torch.no_grad():
        ref = at_temperature(model(x), model, temperature)
        got = head(x)
    for name, t in zip(names, got, strict=True):
        d = float((t - ref[name]).abs().max())
        if d > 1e-5:
            raise ExportError(f"export head differs from the model on {name!r} by {d:.3g}; "
                              "the model's forward changed: update asgexport.AsgExportHead")
    out = Path(out_path)
    tmp = out.with_name(f".{out.name}.raw{os.getpid()}")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                head, (x,), str(tmp), input_names=["input"], output_names=list(names),
                dynamic_axes={n: {0: "batch"} for n in ("input", *names)},
                opset_version=int(opset), dynamo=False, do_constant_folding=True)
        proto = onnx.load(str(tmp))
    finally:
        if tmp.exists():
            tmp.unlink()
    inline_identity_initializers(proto)
    decode = {"asgpose.decode_temperature": f"{float(temperature):g}",
              "asgpose.flip_average": "1" if flip_average else "0"}
    set_metadata(proto, model_metadata(model, names, data_license,
                                       {**decode, **(extra_metadata or {})}))
    onnx.checker.check_model(proto)
    return save_model_atomic(proto, out)
