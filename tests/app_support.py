"""Helpers for the asgapp tests: a stand-in pose model with the asgexport ONNX contract.

The stand-in is built with ``onnx.helper`` in a temporary folder (never shipped): input
``input`` (B, 3, S, S), outputs ``matrix`` (B, 3, 3) and ``asg`` (B, 3, 2), the
``asgpose.*`` metadata. Its "pose" is a fixed linear map of the crop's mean colour and
layout (a 4x4 average pool), so it is deterministic and differs between faces.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
INPUT_SIZE = 64


def make_standin_model(path: Path, input_size: int = INPUT_SIZE, seed: int = 0,
                       fixed_batch: bool = False, output_name: str = "matrix",
                       metadata_extra: dict[str, str] | None = None) -> Path:
    import pytest

    onnx = pytest.importorskip("onnx", reason="the stand-in model is built with onnx")
    from onnx import TensorProto, helper, numpy_helper

    from asgpose.preprocess import metadata

    rng = np.random.default_rng(seed)
    S = input_size
    k = S // 4
    feat = 3 * 4 * 4
    W = rng.normal(scale=0.3, size=(feat, 9)).astype(np.float32)
    b = np.eye(3, dtype=np.float32).reshape(9) * 0.8
    W2 = rng.normal(scale=0.1, size=(feat, 6)).astype(np.float32)
    batch = 1 if fixed_batch else "B"
    nodes = [
        helper.make_node("AveragePool", ["input"], ["pooled"], kernel_shape=[k, k],
                         strides=[k, k]),
        helper.make_node("Flatten", ["pooled"], ["flat"], axis=1),
        helper.make_node("Gemm", ["flat", "W", "b"], ["m9"]),
        helper.make_node("Reshape", ["m9", "shape33"], [output_name]),
        helper.make_node("MatMul", ["flat", "W2"], ["a6"]),
        helper.make_node("Reshape", ["a6", "shape32"], ["asg"]),
    ]
    inits = [numpy_helper.from_array(W, "W"), numpy_helper.from_array(b, "b"),
             numpy_helper.from_array(W2, "W2"),
             numpy_helper.from_array(np.array([-1, 3, 3], np.int64), "shape33"),
             numpy_helper.from_array(np.array([-1, 3, 2], np.int64), "shape32")]
    graph = helper.make_graph(
        nodes, "standin",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [batch, 3, S, S])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [batch, 3, 3]),
         helper.make_tensor_value_info("asg", TensorProto.FLOAT, [batch, 3, 2])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    meta = metadata(S) | {"asgpose.model_name": "standin", "asgpose.lattice_size": "0"}
    meta |= metadata_extra or {}
    for key, value in meta.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def run_cli(*args: str, timeout: float = 120, env: dict[str, str] | None = None,
            **kw) -> subprocess.CompletedProcess:
    """``python -m asgapp.cli ARGS`` in a subprocess (text output); ``env`` adds variables."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.run([sys.executable, "-m", "asgapp.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def write_video(path: Path, frames: list[np.ndarray], fps: float = 25.0,
                fourcc: str = "MJPG") -> Path:
    import cv2

    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(f)
    wr.release()
    return path
