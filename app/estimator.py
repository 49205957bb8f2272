"""The pose model (ONNX contract of ``docs/ARCHITECTURE.md``) through onnxruntime.

Input ``input`` ``(B, 3, S, S)``; output ``matrix`` ``(B, 3, 3)`` whose columns are the raw
expected left/down/front vectors. The preprocessing is read from the model's
``metadata_props`` (``asgpose.input_size``, ``asgpose.mean``, ``asgpose.std``,
``asgpose.color_order``), so a model carries its own contract; so is the reference of its
confidence (``asgpose.confidence_quantiles``, :func:`confidence_of`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TypeVar

import numpy as np

from asgpose import crop as crop_mod
from asgpose import geometry, preprocess

from .errors import AppError, ExitCode
from .onnxproto import op_types
from .ortsession import check_providers, resolve_providers, session_options

T = TypeVar("T")

DEFAULT_MODEL_FILE = "asgpose_default.onnx"
#: The shipped model's int8 copy (``asgexport.quantize``: static QDQ for onnxruntime).
DEFAULT_INT8_FILE = "asgpose_default_int8.onnx"


def default_model_path(int8: bool = False) -> Path:
    """Where the shipped model (``int8``: its int8 copy) lives (package data
    ``asgapp/models/``); may not exist."""
    name = DEFAULT_INT8_FILE if int8 else DEFAULT_MODEL_FILE
    return Path(str(resources.files("asgapp") / "models" / name))


@dataclass
class Poses:
    """Pose of each face: ``R`` ``(K, 3, 3)`` rotations, ``euler_deg`` ``(K, 3)`` as
    (pitch, yaw, roll), ``confidence`` ``(K,)`` in [0, 1] (:func:`confidence_of`)."""

    R: np.ndarray
    euler_deg: np.ndarray
    confidence: np.ndarray

    @staticmethod
    def empty() -> Poses:
        return Poses(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0))


#: The metadata key of a model's confidence reference (docs/ARCHITECTURE.md, ONNX contract).
CONFIDENCE_KEY = "asgpose.confidence_quantiles"


@dataclass(frozen=True)
class ConfidenceQuantiles:
    """The reference distributions of a model's two uncertainty scores, measured on its
    synthetic validation split when it was shipped (``asgexport.confidence``): ``one_minus_norm``
    ``(K1,)`` quantiles of 1 - the mean column norm of the raw matrix, ``abs_yaw`` ``(K2,)``
    quantiles of the predicted |yaw| in degrees; each nondecreasing, at the probabilities
    ``i / (K - 1)``, ``i = 0 .. K - 1``."""

    one_minus_norm: np.ndarray
    abs_yaw: np.ndarray
    #: Quantiles of the points' residual from the rigid template (a file with a points head,
    #: ``asgexport.points``); None: the confidence has the two scores above.
    points_residual: np.ndarray | None = None


def empirical_cdf(x: np.ndarray | float, table: np.ndarray) -> np.ndarray:
    """The CDF that the quantile ``table`` ``(K,)`` (nondecreasing, at probabilities
    ``i / (K - 1)``) describes, at ``x`` (any shape; same shape out, float64).

    Linear between the table's points; 0 below its first value and 1 above its last
    (clamped); where ``x`` equals a run of equal values ``table[a..b]`` (a plateau of the
    data), the middle of their probabilities, ``(a + b) / 2 / (K - 1)``, as a mid-rank: the
    function is nondecreasing and a tie is not ranked by the side it is read from. NaN stays
    NaN. ``cpp/src/estimator.cpp`` ``empirical_cdf`` computes the same expressions.
    """
    q = np.asarray(table, np.float64)
    xs = np.asarray(x, np.float64)
    last = len(q) - 1
    lo = np.searchsorted(q, xs, side="left")   # how many table values are < x
    hi = np.searchsorted(q, xs, side="right")  # how many are <= x
    i = np.clip(lo - 1, 0, last - 1)
    j = i + 1
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (i + (xs - q[i]) / (q[j] - q[i])) / last
    out = np.where(lo < hi, (lo + hi - 1) / 2.0 / last, between)
    out = np.where((lo == hi) & (lo == 0), 0.0, out)
    out = np.where((lo == hi) & (lo == last + 1), 1.0, out)
    return np.where(np.isnan(xs), np.nan, out)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _numbers(v: object, name: str, size_ok: Callable[[int], bool], sizes: str) -> np.ndarray:
    """A JSON list of finite numbers, checked in the C++ reader's order: a list whose length
    ``size_ok`` accepts (``sizes`` says which, for the message), numbers only, finite."""
    if not isinstance(v, list) or not size_ok(len(v)):
        raise ValueError(f"'{name}' must be a list of {sizes}")
    # bool is an int in Python, but true/false are not numbers in JSON (nor in the C++ reader).
    if not all(isinstance(t, int | float) and not isinstance(t, bool) for t in v):
        raise ValueError(f"'{name}' must hold numbers only")
    if not all(math.isfinite(float(t)) for t in v):
        raise ValueError(f"'{name}' must hold finite numbers")
    return np.asarray(v, np.float64)


def _table(obj: dict, name: str) -> np.ndarray:
    q = _numbers(obj.get(name), name, lambda n: n >= 2, "at least 2 numbers")
    if np.any(np.diff(q) < 0):
        raise ValueError(f"'{name}' must be nondecreasing")
    return q


def confidence_quantiles_from_metadata(meta: Mapping[str, str],
                                       path: Path | str = "") -> ConfidenceQuantiles | None:
    """``asgpose.confidence_quantiles`` -> :class:`ConfidenceQuantiles`; None when the key is
    absent or empty (an older file: the confidence stays the mean column norm).

    The value is a JSON object with the lists ``one_minus_norm`` and ``abs_yaw``, and
    optionally ``points_residual`` (the other keys, such as ``source`` and ``n``, describe
    where the tables come from and are not read).
    Anything malformed is a model error (exit 7), as in the C++ client.
    """
    return _metadata_object(meta, CONFIDENCE_KEY, path, lambda obj: ConfidenceQuantiles(
        _table(obj, "one_minus_norm"), _table(obj, "abs_yaw"),
        _table(obj, "points_residual") if "points_residual" in obj else None))


def _metadata_object(meta: Mapping[str, str], key: str, path: Path | str,
                     read: Callable[[dict], T]) -> T | None:
    """``read`` of the JSON object under ``key``; None when absent or empty. Not JSON, not an
    object, or a ``ValueError`` of ``read``: a model error (exit 7), as in the C++ client."""
    text = meta.get(key, "")
    if not text:
        return None
    try:
        # parse_constant: NaN and Infinity are not JSON (the C++ reader refuses them too).
        obj = json.loads(text, parse_constant=_reject_constant)
        if not isinstance(obj, dict):
            raise ValueError("not a JSON object")
        return read(obj)
    except (ValueError, RecursionError) as e:
        # The value is a few kB: the message names the key and the fault, not the value.
        raise AppError(ExitCode.MODEL_INVALID, f"{path}: bad model metadata {key} ({e})") from e


#: The metadata key of the rigid face the points head's points are scored against.
TEMPLATE_KEY = "asgpose.points_template"
#: Fewest template points: a weak-perspective fit has 8 unknowns (2 x 3 map and a shift).
MIN_TEMPLATE_POINTS = 4


def points_template_from_metadata(meta: Mapping[str, str],
                                  path: Path | str = "") -> np.ndarray | None:
    """``asgpose.points_template`` -> the template ``(K, 3)``; None when absent or empty.

    The value is a JSON object whose ``xyz`` is a flat list of ``3 K`` finite numbers
    (``K >= 4``, points not all in one plane). Anything else is a model error (exit 7), as in
    the C++ client.
    """
    def read(obj: dict) -> np.ndarray:
        X = _numbers(obj.get("xyz"), "xyz",
                     lambda n: n >= 3 * MIN_TEMPLATE_POINTS and n % 3 == 0,
                     f"3 K numbers, K >= {MIN_TEMPLATE_POINTS}").reshape(-1, 3)
        # The fit solves with Xc^T Xc: a flat or degenerate template has no solution.
        sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
        if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
            raise ValueError("'xyz' points must not lie in one plane")
        return X

    return _metadata_object(meta, TEMPLATE_KEY, path, read)


def confidence_of(matrix: np.ndarray, yaw_deg: np.ndarray,
                  quantiles: ConfidenceQuantiles | None,
                  points_residual: np.ndarray | None = None) -> np.ndarray:
    """Per-face confidence in [0, 1] from the raw (flip-averaged) ``matrix`` ``(K, 3, 3)``,
    the predicted yaw ``(K,)`` in degrees and, for a file with a points head, the points'
    residual ``(K,)`` (:func:`asgpose.geometry.points_residual`, crop and mirror averaged).

    With ``quantiles``: ``1 - (F_norm(1 - norm) + F_yaw(|yaw|)) / 2``, ``norm`` the mean
    column norm (the mean resultant length of the three heads' distributions) and ``F_*``
    the model's :func:`empirical_cdf` on its synthetic validation split: the average of two
    percentiles of unsureness, a spread distribution and a turned face (real profiles are the
    hard faces), each scored against the model's own training-domain data. When the tables
    have ``points_residual``, its percentile is a third term of the average (points far from
    any view of a rigid face). Nothing is fitted to real faces. Without tables (an older
    file): the mean column norm, as before.
    """
    M = np.asarray(matrix, np.float64).reshape(-1, 3, 3)
    norm = np.linalg.norm(M, axis=-2).mean(axis=-1)
    if quantiles is None:
        return norm
    u = (empirical_cdf(1.0 - norm, quantiles.one_minus_norm)
         + empirical_cdf(np.abs(np.asarray(yaw_deg, np.float64)), quantiles.abs_yaw))
    if quantiles.points_residual is None:
        return 1.0 - u / 2.0
    if points_residual is None:
        raise ValueError("these confidence tables need the points' residual (points_residual)")
    u = u + empirical_cdf(np.asarray(points_residual, np.float64), quantiles.points_residual)
    return 1.0 - u / 3.0


def postprocess(matrix: np.ndarray, quantiles: ConfidenceQuantiles | None = None,
                points_residual: np.ndarray | None = None) -> Poses:
    """Raw ``(K, 3, 3)`` expected vectors -> rotations, Euler angles and confidence
    (:func:`confidence_of`; ``quantiles`` None: the mean column norm)."""
    M = np.asarray(matrix, np.float64).reshape(-1, 3, 3)
    R = geometry.nearest_rotation(M)
    euler = geometry.matrix_to_euler_deg(R)
    return Poses(R, euler, confidence_of(M, euler[:, 1], quantiles, points_residual))


def residual_of(points: np.ndarray, template: np.ndarray,
                points_mirrored: np.ndarray | None = None) -> np.ndarray:
    """The ``points`` output ``(K, P, 2)`` -> each face's residual from ``template``
    (:func:`asgpose.geometry.points_residual`), averaged with the mirrored crop's when given
    (the mirror's points are those of the mirrored face, scored against the same template)."""
    if points_mirrored is None:
        return geometry.points_residual(np.asarray(points, np.float64), template)
    k = len(points)
    # One batched fit of both halves: numpy's per-call overhead is most of the cost here.
    r = geometry.points_residual(np.concatenate([points, points_mirrored]).astype(np.float64),
                                 template)
    return 0.5 * (r[:k] + r[k:])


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
        #: The confidence's reference tables (None: the file has none; mean column norm).
        self.confidence_quantiles = confidence_quantiles_from_metadata(meta, path)
        #: The rigid face of the points head (``asgexport.points``; None: no head in use).
        self.points_template = points_template_from_metadata(meta, path)
        if self.points_template is not None and "points" not in outputs:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{path}: has {TEMPLATE_KEY} but no output 'points' (B, K, 2)")
        q = self.confidence_quantiles
        if q is not None and q.points_residual is not None and self.points_template is None:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{path}: {CONFIDENCE_KEY} has points_residual but the model has no "
                           f"{TEMPLATE_KEY}")
        self._outputs = ["matrix"] if self.points_template is None else ["matrix", "points"]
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
            outs = self.session.run(self._outputs, {"input": x})
        except Exception as e:
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{self.path}: model does not run on (1, 3, {self.input_size}, "
                           f"{self.input_size}) input ({e})") from e
        if np.asarray(outs[0]).shape != (1, 3, 3):
            raise AppError(ExitCode.MODEL_INVALID,
                           f"{self.path}: output 'matrix' has shape {np.asarray(outs[0]).shape}, "
                           "expected (B, 3, 3)")
        if self.points_template is not None:
            want = (1, len(self.points_template), 2)
            got = np.asarray(outs[1])
            if got.shape != want or got.dtype != np.float32:
                raise AppError(ExitCode.MODEL_INVALID,
                               f"{self.path}: output 'points' is {got.dtype} {got.shape}, "
                               f"expected float32 {want} for its {TEMPLATE_KEY}")

    def crops(self, frame_bgr: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """``(K, S, S, 3)`` uint8 crops framed by ``crop.crop_box_from_detection``."""
        S = self.input_size
        out = np.empty((len(boxes), S, S, 3), np.uint8)
        for k, b in enumerate(np.asarray(boxes, np.float64).reshape(-1, 4)):
            out[k] = crop_mod.crop(frame_bgr, crop_mod.crop_box_from_detection(b), S)
        return out

    def infer(self, crops_bgr: np.ndarray) -> np.ndarray:
        """``(K, S, S, 3)`` BGR crops -> raw ``(K, 3, 3)`` matrix output."""
        return self.infer_scores(crops_bgr)[0]

    def infer_scores(self, crops_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``(K, S, S, 3)`` BGR crops -> raw ``(K, 3, 3)`` and the points' residual ``(K,)``
        (None without a points head), as :meth:`forward_scores`."""
        if len(crops_bgr) == 0:
            return np.zeros((0, 3, 3)), (None if self.points_template is None else np.zeros(0))
        return self.forward_scores(self.to_input(crops_bgr))

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        """BGR crops -> network input, in this model's colour order and statistics."""
        return preprocess.to_network_input(crops_bgr, self.spec)

    def forward(self, x: np.ndarray, flip_average: bool | None = None) -> np.ndarray:
        """Network input ``(K, 3, S, S)`` -> raw ``(K, 3, 3)``, flip-averaged when
        ``flip_average`` (None: ``self.flip_average``) says so."""
        return self.forward_scores(x, flip_average)[0]

    def forward_scores(self, x: np.ndarray, flip_average: bool | None = None
                       ) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`forward`, and each crop's points residual (:func:`residual_of`, crop and
        mirror averaged under flip averaging; None without a points head): one batch of
        twice the crops when flipping, as :func:`flip_averaged`."""
        flip = self.flip_average if flip_average is None else flip_average
        k = len(x)
        if flip:
            x = np.concatenate([x, np.ascontiguousarray(x[..., ::-1])])
        outs = self._run_outputs(x)
        raw = geometry.flip_average(outs[0][:k], outs[0][k:]) if flip else outs[0]
        if self.points_template is None:
            return raw, None
        pts = outs[1]
        return raw, residual_of(pts[:k], self.points_template, pts[k:] if flip else None)

    def _run(self, x: np.ndarray) -> np.ndarray:
        return self._run_outputs(x)[0]

    def _run_outputs(self, x: np.ndarray) -> list[np.ndarray]:
        x = np.ascontiguousarray(x, np.float32)
        if self.max_batch == 1:
            runs = [self.session.run(self._outputs, {"input": x[i:i + 1]})
                    for i in range(len(x))]
            return [np.concatenate([r[j] for r in runs]) for j in range(len(self._outputs))]
        return self.session.run(self._outputs, {"input": x})

    def estimate(self, frame_bgr: np.ndarray, boxes: np.ndarray) -> Poses:
        if len(boxes) == 0:
            return Poses.empty()
        raw, residual = self.infer_scores(self.crops(frame_bgr, boxes))
        return postprocess(raw, self.confidence_quantiles, residual)

    __call__ = estimate
