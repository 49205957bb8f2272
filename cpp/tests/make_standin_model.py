"""A stand-in pose model with the ONNX contract of docs/ARCHITECTURE.md, for parity tests.

Input ``input`` (B, 3, S, S) -> ``matrix`` (B, 3, 3), ``asg`` (B, 3, 2), with the asgpose.*
metadata. Random but fixed weights: a strided convolution, ReLU, global average pool and a
linear layer added to 0.8 * identity, so the poses vary with the crop and stay away from
gimbal lock. Built with onnx.helper only (no torch), opset 17 like the exporter.

    python make_standin_model.py OUT.onnx [--size 224] [--no-metadata] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from asgpose import preprocess  # noqa: E402


def build(size: int = 224, metadata: bool = True, seed: int = 0) -> onnx.ModelProto:
    rng = np.random.default_rng(seed)
    c = 16
    conv_w = (rng.normal(size=(c, 3, 8, 8)) / 8.0).astype(np.float32)
    conv_b = rng.normal(size=c).astype(np.float32) * 0.1
    fc_w = (rng.normal(size=(15, c)) * 0.6).astype(np.float32)  # (out, in) as torch
    fc_b = np.concatenate([0.8 * np.eye(3).reshape(-1), np.ones(6)]).astype(np.float32)
    inits = [
        numpy_helper.from_array(conv_w, "conv_w"), numpy_helper.from_array(conv_b, "conv_b"),
        numpy_helper.from_array(fc_w[:9], "fm_w"), numpy_helper.from_array(fc_b[:9], "fm_b"),
        numpy_helper.from_array(fc_w[9:], "fa_w"), numpy_helper.from_array(fc_b[9:], "fa_b"),
        numpy_helper.from_array(np.array([-1, 3, 3], np.int64), "shape_m"),
        numpy_helper.from_array(np.array([-1, 3, 2], np.int64), "shape_a"),
    ]
    nodes = [
        helper.make_node("Conv", ["input", "conv_w", "conv_b"], ["c1"], kernel_shape=[8, 8],
                         strides=[8, 8]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("GlobalAveragePool", ["r1"], ["p1"]),
        helper.make_node("Flatten", ["p1"], ["f1"], axis=1),
        helper.make_node("Gemm", ["f1", "fm_w", "fm_b"], ["m9"], transB=1),
        helper.make_node("Gemm", ["f1", "fa_w", "fa_b"], ["a6"], transB=1),
        helper.make_node("Reshape", ["m9", "shape_m"], ["matrix"]),
        helper.make_node("Reshape", ["a6", "shape_a"], ["asg"]),
    ]
    graph = helper.make_graph(
        nodes, "asgpose_standin",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["B", 3, size, size])],
        [helper.make_tensor_value_info("matrix", TensorProto.FLOAT, ["B", 3, 3]),
         helper.make_tensor_value_info("asg", TensorProto.FLOAT, ["B", 3, 2])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="asgpose-standin")
    model.ir_version = 8
    if metadata:
        meta = preprocess.metadata(size)
        meta.update({"asgpose.model_name": "standin", "asgpose.version": "0"})
        helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    return model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--no-metadata", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    onnx.save(build(a.size, not a.no_metadata, a.seed), str(a.out))


if __name__ == "__main__":
    main()
