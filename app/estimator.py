"""The pose model (ONNX contract of ``docs/ARCHITECTURE.md``) through onnxruntime.

Input ``input`` ``(B, 3, S, S)``; output ``matrix`` ``(B, 3, 3)`` whose columns are the raw
expected left/down/front vectors. The preprocessing is read from the model's
``metadata_props`` (``asgpose.input_size``, ``asgpose.mean``, ``asgpose.std``,
``asgpose.color_order``), so a model carries its own contract.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from asgpose import crop as crop_mod
from asgpose import geometry, preprocess

from .errors import AppError, ExitCode
from .onnxproto import op_types
from .ortsession import check_providers, resolve_providers, session_options

DEFAULT_MODEL_FILE = "asgpose_default.onnx"


def default_model_path() -> Path:
    """Where the shipped model lives (package data ``asgapp/models/``); may not exist."""
    return Path(str(resources.files("asgapp") / "models" / DEFAULT_MODEL_FILE))


@dataclass
class Poses:
    """Pose of each face: ``R`` ``(K, 3, 3)`` rotations, ``euler_deg`` ``(K, 3)`` as
    (pitch, yaw, roll), ``confidence`` ``(K,)`` mean column norm of the raw matrix."""

    R: np.ndarray
    euler_deg: np.ndarray
    confidence: np.ndarray

    @staticmethod
    def empty() -> Poses:
        return Poses(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0))


def postprocess(matrix: np.ndarray) -> Poses:
    """Raw ``(K, 3, 3)`` expected vectors -> rotations, Euler angles and confidence."""
    M = np.asarray(matrix, np.float64).reshape(-1, 3, 3)
    R = geometry.nearest_rotation(M)
    conf = np.linalg.norm(M, axis=-2).mean(axis=-1)
    return Poses(R, geometry.matrix_to_euler_deg(R), conf)


def flip_averaged(run: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """Test-time flip averaging of any network ``run`` (``(B, 3, S, S)`` -> raw ``(B, 3, 3)``):
    one batch of 2B, the mirrored inputs being the width axis reversed, averaged by
    :func:`asgpose.geometry.flip_average`."""
    out = run(np.concatenate([x, np.ascontiguousarray(x[..., ::-1])]))
    k = len(x)
    return geometry.flip_average(out[:k], out[k:])


#: Operators that name how a model is quantised (:func:`quantization_of`). Dynamic
#: quantisation computes each activation's int8 scale from the whole batch at run time.
DYNAMIC_QUANT_OPS = frozenset({"DynamicQuantizeLinear", "ConvInteger", "MatMulInteger"})
QOPERATOR_OPS = frozenset({"QLinearConv", "QLinearMatMul", "QGemm", "QLinearAdd"})
QDQ_OPS = frozenset({"QuantizeLinear", "DequantizeLinear"})


def quantization_of(ops: set[str]) -> str | None:
    """``"dynamic"``, ``"QOperator"``, ``"QDQ"`` or None (a float model), from the graph's
    operator types. Checked in that order: a QOperator graph also has QuantizeLinear at its
    input, and a dynamic one may have QDQ weights."""
    if ops & DYNAMIC_QUANT_OPS:
        return "dynamic"
    if ops & QOPERATOR_OPS:
        return "QOperator"
    if QDQ_OPS <= ops:
        return "QDQ"
    return None


#: Accepted crop sides S (``asgpose.input_size`` or the declared input), as in the C++ client.
MIN_INPUT_SIZE, MAX_INPUT_SIZE = 16, 4096


def _bad_metadata(path: Path, key: str, value: str, what: str) -> AppError:
    return AppError(ExitCode.MODEL_INVALID, f"{path}: bad model metadata {key}='{value}' ({what})")


def input_size_from(meta: Mapping[str, str], shape: Sequence, path: Path) -> int:
    """The crop side S: ``asgpose.input_size``, else the declared input's fixed size.

    A size the declared input contradicts is refused: a runtime that does not enforce declared
    shapes (cv::dnn) would run the model on the wrong crops and give wrong poses silently.
    """
    declared = [d if isinstance(d, int) and d > 0 else None for d in shape[2:4]]
    text = meta.get("asgpose.input_size", "")
    if not text:
        size = declared[0]
        if size is None or not MIN_INPUT_SIZE <= size <= MAX_INPUT_SIZE:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"pose model has no asgpose.input_size metadata and no fixed input "
                           f"size: {path}")
        return size
    digits = text.strip()
    if not (digits.isascii() and digits.isdigit()
            and MIN_INPUT_SIZE <= int(digits) <= MAX_INPUT_SIZE):
        raise _bad_metadata(path, "asgpose.input_size", text,
                            f"an integer in {MIN_INPUT_SIZE}..{MAX_INPUT_SIZE}")
    size = int(digits)
    if any(d is not None and d != size for d in declared):
        dims = "x".join("?" if d is None else str(d) for d in declared)
        raise AppError(ExitCode.MODEL_INVALID,
                       f"{path}: asgpose.input_size={size} contradicts the declared input size "
                       f"{dims}")
    return size


def spec_from(meta: Mapping[str, str], path: Path) -> preprocess.InputSpec:
    """:func:`asgpose.preprocess.spec_from_metadata`, with finite means and positive stds.

    A zero std divides by zero: NaN inputs, then a failed SVD on the first face.
    """
    try:
        spec = preprocess.spec_from_metadata(meta)
    except (TypeError, ValueError) as e:
        raise AppError(ExitCode.MODEL_INVALID, f"{path}: bad asgpose metadata ({e})") from e
    # float32: the precision the input is computed in (1e40 overflows there).
    with np.errstate(over="ignore"):
        mean = np.asarray(spec.mean, np.float32)
        std = np.asarray(spec.std, np.float32)
    if not np.all(np.isfinite(mean)):
        raise _bad_metadata(path, "asgpose.mean", meta.get("asgpose.mean", ""),
                            "3 finite numbers")
    if not (np.all(np.isfinite(std)) and np.all(std > 0)):
        raise _bad_metadata(path, "asgpose.std", meta.get("asgpose.std", ""),
                            "3 positive numbers")
    return spec


class PoseEstimator:
    """``estimate(frame_bgr, boxes (K, 4))`` -> :class:`Poses`, one batched run per frame.

    ``flip_average``: also run each crop mirrored and average the two raw matrices
    (:func:`asgpose.geometry.flip_average`): one batch of twice the crops. None: the model's
    own default, its ``asgpose.flip_average`` metadata (off when absent). ``providers``:
    onnxruntime execution providers (``asgapp.ortsession.resolve_providers``; None: the CPU).
    ``threads``, ``spinning``, ``optimization``: the session options
    (``asgapp.ortsession.session_options``).

    An int8 model (``quantization``: QDQ or QOperator, as ``onnxruntime.quantization``
    writes them, float input and outputs) runs as the float model does. A dynamically
    quantised one runs each crop on its own: its int8 scales come from the whole batch, so
    a face's pose would depend on the other faces of the frame.
    """

    def __init__(self, model_path: str | Path, threads: int = 0,
                 spinning: bool | None = None, flip_average: bool | None = None,
                 providers: str | Sequence[str] | None = None,
                 optimization: str | None = None) -> None:
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise AppError(ExitCode.MODEL_INVALID, f"model not found: {path}")
        provider_list = resolve_providers(providers)
        opts = session_options(threads, spinning, optimization)
        try:
            # From the path, not the bytes: a model with external data finds its files.
            self.session = ort.InferenceSession(str(path), opts, providers=provider_list)
            #: None (float), "QDQ", "QOperator" or "dynamic" (:func:`quantization_of`).
            self.quantization = quantization_of(op_types(path.read_bytes()))
        except Exception as e:  # onnxruntime raises several unrelated types
            raise AppError(ExitCode.MODEL_INVALID,
                           f"cannot load model {path}: not a valid ONNX file ({e})") from e
        check_providers(self.session, provider_list, "pose model")
        self.path = path
        inputs = self.session.get_inputs()
        outputs = {o.name: o for o in self.session.get_outputs()}
        if [i.name for i in inputs] != ["input"] or len(inputs[0].shape) != 4:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{path}: expected one input 'input' (B, 3, S, S), got "
                           f"{[(i.name, i.shape) for i in inputs]}")
        if "matrix" not in outputs:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{path}: expected an output 'matrix' (B, 3, 3), got {sorted(outputs)}")
        # The contract's float32 tensors (a quantised model keeps them): the runtime feeds
        # float32, and an fp16 or uint8 input would only fail, less clearly, on the dry run.
        for what, t in (("input 'input'", inputs[0].type), ("output 'matrix'",
                                                             outputs["matrix"].type)):
            if t != "tensor(float)":
                raise AppError(ExitCode.MODEL_INVALID,
                               f"{path}: {what} must be float32 (tensor(float)), not {t}")
        meta = self.session.get_modelmeta().custom_metadata_map
        shape = inputs[0].shape
        self.input_size = input_size_from(meta, shape, path)
        self.spec = spec_from(meta, path)
        self.flip_average = self.spec.flip_average if flip_average is None else flip_average
        if shape[1] not in (3, None) and not isinstance(shape[1], str):
            raise AppError(ExitCode.MODEL_INVALID, f"{path}: input must have 3 channels")
        # A model exported with a fixed batch of 1 still works, one face per run; so does a
        # dynamically quantised one, whose results would otherwise depend on the batch.
        self.max_batch = 1 if shape[0] == 1 or self.quantization == "dynamic" else 0
        self.metadata = dict(meta)
        self._check_runs()

    def _check_runs(self) -> None:
        x = np.zeros((1, 3, self.input_size, self.input_size), np.float32)
        try:
            out = self.session.run(["matrix"], {"input": x})[0]
        except Exception as e:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{self.path}: model does not run on (1, 3, {self.input_size}, "
                           f"{self.input_size}) input ({e})") from e
        if np.asarray(out).shape != (1, 3, 3):
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{self.path}: output 'matrix' has shape {np.asarray(out).shape}, "
                           "expected (B, 3, 3)")

    def crops(self, frame_bgr: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """``(K, S, S, 3)`` uint8 crops framed by ``crop.crop_box_from_detection``."""
        S = self.input_size
        out = np.empty((len(boxes), S, S, 3), np.uint8)
        for k, b in enumerate(np.asarray(boxes, np.float64).reshape(-1, 4)):
            out[k] = crop_mod.crop(frame_bgr, crop_mod.crop_box_from_detection(b), S)
        return out

    def infer(self, crops_bgr: np.ndarray) -> np.ndarray:
        """``(K, S, S, 3)`` BGR crops -> raw ``(K, 3, 3)`` matrix output."""
        if len(crops_bgr) == 0:
            return np.zeros((0, 3, 3))
        return self.forward(self.to_input(crops_bgr))

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        """BGR crops -> network input, in this model's colour order and statistics."""
        return preprocess.to_network_input(crops_bgr, self.spec)

    def forward(self, x: np.ndarray, flip_average: bool | None = None) -> np.ndarray:
        """Network input ``(K, 3, S, S)`` -> raw ``(K, 3, 3)``, flip-averaged when
        ``flip_average`` (None: ``self.flip_average``) says so."""
        flip = self.flip_average if flip_average is None else flip_average
        return flip_averaged(self._run, x) if flip else self._run(x)

    def _run(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, np.float32)
        if self.max_batch == 1:
            return np.concatenate([self.session.run(["matrix"], {"input": x[i:i + 1]})[0]
                                   for i in range(len(x))])
        return self.session.run(["matrix"], {"input": x})[0]

    def estimate(self, frame_bgr: np.ndarray, boxes: np.ndarray) -> Poses:
        if len(boxes) == 0:
            return Poses.empty()
        return postprocess(self.infer(self.crops(frame_bgr, boxes)))

    __call__ = estimate
