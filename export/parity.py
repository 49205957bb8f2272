"""Numerical parity of an exported model: torch vs onnxruntime, and vs Debian OpenCV 4.6 DNN.

OpenCV 4.6 is what the C++ client links; its Python binding lives in the system interpreter
(``/usr/bin/python3`` with Debian's ``python3-opencv``), so the check runs there in a
subprocess, exchanging ``.npy`` files.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

SYSTEM_PYTHON = "/usr/bin/python3"
TOLERANCE = 1e-4

# Run by the system python: load the net, forward each batch, save the named outputs.
_CV_SCRIPT = r"""
import json, sys
import numpy as np
import cv2
model, folder, names = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
info = {"cv2": cv2.__version__, "batches": []}
net = cv2.dnn.readNetFromONNX(model)
k = 0
while True:
    try:
        x = np.load(f"{folder}/x{k}.npy")
    except FileNotFoundError:
        break
    net.setInput(x, "input")
    outs = net.forward(names)
    for n, o in zip(names, outs):
        np.save(f"{folder}/cv{k}_{n}.npy", np.asarray(o, np.float32))
    info["batches"].append(int(x.shape[0]))
    k += 1
print(json.dumps(info))
"""


def sample_inputs(size: int, batches: tuple[int, ...] = (1, 2), seed: int = 0) -> list[np.ndarray]:
    """Deterministic inputs on the scale of normalised images. -> list of ``(b, 3, S, S)``."""
    rng = np.random.default_rng(seed)
    return [rng.normal(0.0, 1.0, size=(b, 3, size, size)).astype(np.float32) for b in batches]


def torch_outputs(model, x: np.ndarray, names: tuple[str, ...], temperature: float = 1.0
                  ) -> dict[str, np.ndarray]:
    """The model's outputs, decoded at ``temperature`` as the exported file is."""
    import torch

    with torch.no_grad():
        from .onnx_export import at_temperature

        out = at_temperature(model.eval()(torch.from_numpy(x)), model, temperature)
    return {n: out[n].float().numpy() for n in names}


def file_temperature(onnx_path: str | Path) -> float:
    """The file's ``asgpose.decode_temperature`` (1 when absent: files exported before it)."""
    import onnx

    proto = onnx.load(str(onnx_path), load_external_data=False)
    meta = {p.key: p.value for p in proto.metadata_props}
    return float(meta.get("asgpose.decode_temperature", "1"))


def ort_outputs(onnx_path: str | Path, x: np.ndarray) -> dict[str, np.ndarray]:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, {"input": x}), strict=True))


def max_abs_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Per output name present in both; shapes compared by element count (OpenCV adds dims)."""
    out = {}
    for k in a:
        if k in b:
            if a[k].size != b[k].size:
                out[k] = float("inf")
            else:
                out[k] = float(np.abs(a[k].reshape(-1) - b[k].reshape(-1)).max())
    return out


def check_onnxruntime(model, onnx_path: str | Path, batches: tuple[int, ...] = (1, 2)
                      ) -> dict[str, Any]:
    """torch model vs onnxruntime on the exported file. -> ``{"max_abs": {name: d}, "ok"}``."""
    size = int(model.config["input_size"])
    temperature = file_temperature(onnx_path)
    worst: dict[str, float] = {}
    for x in sample_inputs(size, batches):
        got = ort_outputs(onnx_path, x)
        ref = torch_outputs(model, x, tuple(got), temperature)
        for k, d in max_abs_diff(ref, got).items():
            worst[k] = max(worst.get(k, 0.0), d)
    return {"max_abs": worst, "ok": all(d <= TOLERANCE for d in worst.values())}


def system_cv2_version(python: str = SYSTEM_PYTHON) -> str | None:
    """``cv2.__version__`` of the system interpreter, or None when it has no cv2."""
    if not shutil.which(python) and not Path(python).exists():
        return None
    try:
        r = subprocess.run([python, "-c", "import cv2; print(cv2.__version__)"],
                           capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def opencv_outputs(onnx_path: str | Path, inputs: list[np.ndarray], names: tuple[str, ...],
                   python: str = SYSTEM_PYTHON) -> tuple[list[dict[str, np.ndarray]], str]:
    """Forward ``inputs`` through the system OpenCV DNN. -> (outputs per input, cv2 version).

    Raises ``RuntimeError`` with OpenCV's last message line when it cannot load or run.
    """
    with tempfile.TemporaryDirectory(prefix="asgcv") as d:
        for k, x in enumerate(inputs):
            np.save(f"{d}/x{k}.npy", np.ascontiguousarray(x, np.float32))
        r = subprocess.run([python, "-c", _CV_SCRIPT, str(onnx_path), d, ",".join(names)],
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            lines = [ln.strip() for ln in (r.stderr or r.stdout).splitlines() if ln.strip()]
            last = lines[-1] if lines else f"rc {r.returncode}"
            raise RuntimeError(f"OpenCV DNN failed: {last}")
        info = json.loads(r.stdout.strip().splitlines()[-1])
        outs = [{n: np.load(f"{d}/cv{k}_{n}.npy") for n in names} for k in range(len(inputs))]
    return outs, info["cv2"]


def check_opencv(model, onnx_path: str | Path, batches: tuple[int, ...] = (1, 2),
                 python: str = SYSTEM_PYTHON) -> dict[str, Any]:
    """torch vs the system OpenCV DNN. -> ``{"cv2", "max_abs", "ok"}``; ``{"skipped": why}``
    when the system interpreter has no cv2; ``{"error": line, "ok": False}`` when it fails."""
    version = system_cv2_version(python)
    if version is None:
        return {"skipped": f"{python} has no cv2"}
    import onnx

    proto = onnx.load(str(onnx_path), load_external_data=False)
    names = tuple(o.name for o in proto.graph.output)
    size = int(model.config["input_size"])
    inputs = sample_inputs(size, batches)
    try:
        outs, version = opencv_outputs(onnx_path, inputs, names, python)
    except RuntimeError as e:
        return {"cv2": version, "error": str(e), "ok": False}
    temperature = file_temperature(onnx_path)
    worst: dict[str, float] = {}
    for x, got in zip(inputs, outs, strict=True):
        ref = torch_outputs(model, x, names, temperature)
        for k, d in max_abs_diff(ref, got).items():
            worst[k] = max(worst.get(k, 0.0), d)
    return {"cv2": version, "batches": list(batches), "max_abs": worst,
            "ok": all(d <= TOLERANCE for d in worst.values())}


def check_opencv_vs_onnxruntime(onnx_path: str | Path, size: int,
                                batches: tuple[int, ...] = (1, 2),
                                python: str = SYSTEM_PYTHON) -> dict[str, Any]:
    """Every output of the file in the system OpenCV DNN against onnxruntime: the check for a
    file whose outputs have no torch model behind them (a points head spliced in by
    ``asgexport.points``, a file re-shipped without its checkpoint). Same return as
    :func:`check_opencv`."""
    version = system_cv2_version(python)
    if version is None:
        return {"skipped": f"{python} has no cv2"}
    import onnx

    proto = onnx.load(str(onnx_path), load_external_data=False)
    names = tuple(o.name for o in proto.graph.output)
    inputs = sample_inputs(size, batches)
    try:
        outs, version = opencv_outputs(onnx_path, inputs, names, python)
    except RuntimeError as e:
        return {"cv2": version, "error": str(e), "ok": False}
    worst: dict[str, float] = {}
    for x, got in zip(inputs, outs, strict=True):
        for k, d in max_abs_diff(ort_outputs(onnx_path, x), got).items():
            worst[k] = max(worst.get(k, 0.0), d)
    return {"cv2": version, "batches": list(batches), "max_abs": worst,
            "ok": all(d <= TOLERANCE for d in worst.values())}
