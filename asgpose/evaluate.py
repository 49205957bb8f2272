"""Benchmark evaluation of a checkpoint or an exported ONNX model on a labelled dataset.

The input path is the runtime's: image -> crop box (the protocol box of the record, or the
YuNet detection framed by :func:`asgpose.crop.crop_box_from_detection`) ->
:func:`asgpose.crop.crop` -> :func:`asgpose.preprocess.to_input` -> model ``matrix`` ->
:func:`asgpose.geometry.nearest_rotation`.
Checkpoint and ONNX share every step but the forward pass, so their figures agree to the
export's numerical precision. An ONNX file runs through the runtime's own estimator
(``asgapp.estimator``) and flip averaging, imported when needed: ``asgpose`` imports without
``asgapp``, and ``asgapp`` never imports this module.

Torch is imported only for checkpoints.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from asgpose import crop as crop_mod
from asgpose import geometry, preprocess
from asgpose.atomic import csv_text, write_text_atomic
from asgpose.errors import UserError

FORMATS = ("aflw2000", "biwi", "biwi-npz", "300wlp", "csv", "aflw-yaw", "opal23")
CROPS = ("landmarks", "detector")
#: |true yaw| bins of the per-bin MAE, degrees: [0, 30), [30, 60), [60, 99].
YAW_BINS = ((0.0, 30.0, "0-30"), (30.0, 60.0, "30-60"), (60.0, 99.0, "60-99"))


class EvalError(UserError):
    """Bad input to the evaluation (reported as one line by the CLI)."""


# ----------------------------------------------------------------------------- datasets


def read_dataset(fmt: str, root: str | Path) -> list:
    """``--format`` name and path -> list of ``PoseRecord`` with the benchmark protocol
    (angle filter, protocol crop box) of the readers in :mod:`asgpose.datasets`."""
    from asgpose.datasets import canonical_format
    from asgpose.datasets import read_dataset as _read

    root = Path(root)
    try:
        fmt = canonical_format(fmt)
    except ValueError:
        raise EvalError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}") from None
    if not root.exists():
        raise EvalError(f"data path not found: {root}")

    if fmt == "biwi" and root.is_file():
        fmt = "biwi-npz"
    try:
        recs = _read(root, fmt)
    except (OSError, ValueError, KeyError) as e:
        raise EvalError(f"cannot read {fmt} data at {root}: {' '.join(str(e).split())}") from e
    if not recs:
        raise EvalError(f"no labelled image in {root} (format {fmt})")
    return recs


# ----------------------------------------------------------------------------- predictors


class OnnxPredictor:
    """An exported model exactly as the runtime runs it: :class:`asgapp.estimator.PoseEstimator`
    (session, contract and metadata checks, preprocessing). ``predict`` ``(B,3,S,S)`` ->
    ``(B,3,3)`` raw; ``flip_average`` is the file's default, applied by :func:`as_run`."""

    def __init__(self, path: str | Path, threads: int = 0):
        try:
            from asgapp.errors import AppError
            from asgapp.estimator import PoseEstimator
        except ImportError as e:
            raise EvalError("ONNX evaluation runs the runtime's estimator (asgapp.estimator), "
                            "which is not available") from e
        path = Path(path)
        try:
            # Unflipped here: FlipAveraged does it, for checkpoints alike.
            self.estimator = PoseEstimator(path, threads=threads, flip_average=False)
        except AppError as e:
            raise EvalError(e.message) from e
        self.session = self.estimator.session
        self.input_size = self.estimator.input_size
        self.spec = self.estimator.spec
        self.flip_average = self.spec.flip_average
        self.description = f"onnx:{path.name}"

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return self.estimator.to_input(crops_bgr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.estimator.forward(x, flip_average=False)


class TorchPredictor:
    """A :class:`asgpose.models.PoseModel`, run in eval mode.

    ``predict`` ``(B,3,S,S)`` -> ``(B,3,3)``."""

    def __init__(self, model, device: Any = "cpu"):
        import torch

        self.model, self.device = model, torch.device(device)
        self.flip_average = False  # a checkpoint is the raw model: no runtime default
        self.input_size = int(model.config.get("input_size", 0)) or None
        self.description = f"torch:{model.config.get('name', '?')}"

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return preprocess.to_input(crops_bgr)  # what training fed the model

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch

        was_training = self.model.training
        self.model.eval()
        try:
            with torch.no_grad():
                t = torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(self.device)
                return self.model(t)["matrix"].float().cpu().numpy()
        finally:
            self.model.train(was_training)


class FlipAveraged:
    """Any predictor, run on the batch and its mirror, raw matrices averaged: the runtime's
    :func:`asgapp.estimator.flip_averaged`, as ``asgapp --flip-average`` runs it."""

    def __init__(self, inner: OnnxPredictor | TorchPredictor):
        self.inner = inner
        self.input_size = inner.input_size
        self.description = f"{inner.description}+flip"

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return self.inner.to_input(crops_bgr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        from asgapp.estimator import flip_averaged

        return flip_averaged(self.inner.predict, x)


def as_run(predictor, flip_average: bool | None = None):
    """``predictor`` as ``asgapp`` runs it: flip-averaged when ``flip_average`` says so, or, for
    None, when the model's own default (``predictor.flip_average``) does."""
    flip = getattr(predictor, "flip_average", False) if flip_average is None else flip_average
    return FlipAveraged(predictor) if flip else predictor


def default_model() -> Path:
    """The model ``asgapp`` ships, or :class:`EvalError` when none is packaged yet."""
    try:
        from asgapp.estimator import default_model_path
    except ImportError as e:
        raise EvalError("no --model given and asgapp (the packaged default model) is not "
                        "available") from e
    p = Path(default_model_path())
    if not p.is_file():
        raise EvalError(f"no --model given and the default model is missing from this "
                        f"installation ({p}); pass --model PATH")
    return p


def load_predictor(path: str | Path | None, threads: int = 0) -> OnnxPredictor | TorchPredictor:
    """``.onnx`` -> :class:`OnnxPredictor`; anything else is loaded as a torch checkpoint."""
    p = default_model() if path is None else Path(path)
    if not p.is_file():
        raise EvalError(f"model not found: {p}")
    if p.suffix.lower() == ".onnx":
        return OnnxPredictor(p, threads)
    from asgpose.models import load_checkpoint

    try:
        model, _ = load_checkpoint(p)
    except Exception as e:  # noqa: BLE001 - pickle / zip / key errors all mean a bad file
        raise EvalError(f"cannot load checkpoint {p}: {' '.join(str(e).split())[:300]}") from e
    import torch

    if threads:
        torch.set_num_threads(threads)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    return TorchPredictor(model.to(device), device=device)


# ----------------------------------------------------------------------------- crops


class DetectorCropper:
    """Crop boxes from the runtime's YuNet, framed like training.

    The face is the detection that overlaps the record's protocol box most (the labelled
    face when an image has several), else the highest-scored one.
    """

    def __init__(self):
        try:
            from asgapp.detector import YuNet, iou_matrix
        except ImportError as e:
            raise EvalError("--crop detector needs the runtime's detector (asgapp.detector), "
                            "which is not available") from e
        self.detector, self.iou = YuNet(), iou_matrix

    def __call__(self, image: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray | None:
        det = self.detector.detect(image)
        if len(det) == 0:
            return None
        k = 0
        if hint is not None and len(det) > 1:
            iou = self.iou(det.boxes, np.asarray(hint, np.float64))[:, 0]
            k = int(np.argmax(iou)) if iou.max() > 0 else 0
        return crop_mod.crop_box_from_detection(det.boxes[k])


def _box_for(record, image: np.ndarray, cropper: DetectorCropper | None) -> np.ndarray | None:
    if cropper is not None:
        return cropper(image, record.box)
    return crop_mod.box_or_image(record.box, image)


def predict_records(predictor, records: Sequence, size: int, crop: str = "landmarks",
                    batch_size: int = 32, progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Raw model matrices for each record. -> ``(N, 3, 3)`` float64 (NaN where the detector
    found no face) and ``(N,)`` bool ``found``."""
    from asgpose.datasets.records import load_image

    if crop not in CROPS:
        raise EvalError(f"unknown crop {crop!r}; expected one of {', '.join(CROPS)}")
    cropper = DetectorCropper() if crop == "detector" else None
    out = np.full((len(records), 3, 3), np.nan)
    found = np.zeros(len(records), bool)
    pending: list[tuple[int, np.ndarray]] = []

    def flush() -> None:
        if pending:
            x = predictor.to_input(np.stack([c for _, c in pending]))
            m = np.asarray(predictor.predict(x), np.float64).reshape(-1, 3, 3)
            for (i, _), mi in zip(pending, m, strict=True):
                out[i] = mi
            pending.clear()

    it = range(len(records))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="eval", unit="img", dynamic_ncols=True)
    for i in it:
        rec = records[i]
        try:
            image = load_image(rec)
        except (OSError, ValueError) as e:
            raise EvalError(" ".join(str(e).split())) from e
        box = _box_for(rec, image, cropper)
        if box is None:
            continue
        found[i] = True
        pending.append((i, crop_mod.crop(image, box, size)))
        if len(pending) >= batch_size:
            flush()
    flush()
    return out, found


# ----------------------------------------------------------------------------- metrics


def _bins(abs_yaw: np.ndarray) -> list[tuple[str, np.ndarray]]:
    out = []
    for lo, hi, name in YAW_BINS:
        upper = abs_yaw <= hi if hi == YAW_BINS[-1][1] else abs_yaw < hi
        out.append((name, (abs_yaw >= lo) & upper))
    return out


#: Peer pitches (deg) that :func:`pitch_line` fits over: the range the peer is good in, and
#: one where pitch wraps nowhere.
PITCH_LINE_RANGE = 30.0


def pitch_line(pred: np.ndarray, peer: np.ndarray, limit: float = PITCH_LINE_RANGE
               ) -> dict[str, float]:
    """Least-squares line ``pred = slope * peer + at_zero`` over ``|peer| <= limit``.

    ``pred``, ``peer``: ``(N,)`` pitch, degrees. -> ``{"pitch_slope", "pitch_at_zero"}``, both
    NaN with fewer than 3 faces in range or no spread in the peer's pitch.
    """
    m = np.abs(peer) <= limit
    x, y = peer[m].astype(np.float64), pred[m].astype(np.float64)
    if m.sum() < 3 or np.ptp(x) == 0:
        return {"pitch_slope": float("nan"), "pitch_at_zero": float("nan")}
    slope, at_zero = np.polyfit(x, y, 1)
    return {"pitch_slope": float(slope), "pitch_at_zero": float(at_zero)}


def peer_figures(records: Sequence, e_pred: np.ndarray, true_yaw: np.ndarray
                 ) -> dict[str, Any] | None:
    """Pitch and roll against a peer's estimate (``PoseRecord.peer_deg``), where records carry
    one: ``n``, ``pitch_median`` / ``roll_median`` (signed, prediction minus peer),
    ``pitch_mae`` / ``roll_mae``, and the same per |label yaw| bin. A peer is not ground
    truth: these show systematic offsets, they rank nothing. None without a peer.

    Overall only, ``pitch_slope`` and ``pitch_at_zero``: the least-squares line of predicted
    pitch on the peer's, over the faces the peer puts within ``PITCH_LINE_RANGE``. The median
    alone mixes two things, since the set's median pitch is not 0 (-4.7 deg on aflw-yaw-val):
    a model that reads every pitch too small (slope < 1) shows a positive median although it
    is unbiased at 0. The peer's own noise flattens the slope, so compare slopes between
    models, not with 1."""
    have = np.array([r.peer_deg is not None for r in records], bool)
    if not have.any():
        return None
    peer = np.stack([records[i].peer_deg for i in np.flatnonzero(have)])
    d = e_pred[have][:, [0, 2]] - peer[:, [0, 2]]
    d = (d + 180.0) % 360.0 - 180.0  # angles, not numbers: -179 and 179 are 2 apart

    def figures(m: np.ndarray) -> dict[str, Any]:
        if not m.any():
            return {"n": 0}
        return {"n": int(m.sum()), "pitch_median": float(np.median(d[m, 0])),
                "pitch_mae": float(np.abs(d[m, 0]).mean()),
                "roll_median": float(np.median(d[m, 1])),
                "roll_mae": float(np.abs(d[m, 1]).mean())}

    out = figures(np.ones(len(d), bool))
    out.update(pitch_line(e_pred[have][:, 0], peer[:, 0]))
    out["bins"] = {name: figures(m) for name, m in _bins(np.abs(true_yaw[have]))}
    return out


def summarize(records: Sequence, matrices: np.ndarray, found: np.ndarray,
              crop: str = "landmarks") -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Figures of the found faces and one row per record.

    Full-pose data: ``pose_metrics`` keys (``n``, ``mae``, ``pitch``, ``yaw``, ``roll``,
    ``maev``, ...), ``yaw_median`` and ``bins`` (per |yaw| bin ``n``, ``mae``, ``pitch``,
    ``yaw``, ``roll``, ``maev``). Yaw-only data: ``yaw``, ``yaw_median``, per-bin ``yaw``;
    ``mae``, ``pitch``, ``roll``, ``maev`` are None. Always ``n_total``, ``n_missed``, ``crop``.
    """
    yaw_only = any(r.R is None for r in records)
    idx = np.flatnonzero(found)
    M = matrices[idx]
    R_pred = geometry.nearest_rotation(M) if len(idx) else np.zeros((0, 3, 3))
    e_pred = geometry.matrix_to_euler_deg(R_pred)
    conf = np.linalg.norm(M, axis=-2).mean(axis=-1) if len(idx) else np.zeros(0)
    sel = [records[i] for i in idx]
    result: dict[str, Any] = {"n_total": len(records), "n_missed": int(len(records) - len(idx)),
                              "crop": crop}
    rows: list[dict[str, Any]] = []
    if yaw_only:
        true_yaw = np.array([r.yaw_deg for r in sel], np.float64)
        err = np.abs(e_pred[:, 1] - true_yaw)
        result.update({"n": len(idx), "mae": None, "pitch": None, "roll": None, "maev": None,
                       "yaw": float(err.mean()) if len(idx) else None,
                       "yaw_median": float(np.median(err)) if len(idx) else None})
        result["bins"] = {name: {"n": int(m.sum()),
                                 "yaw": float(err[m].mean()) if m.any() else None}
                          for name, m in _bins(np.abs(true_yaw))}
        for k, r in enumerate(sel):
            rows.append({"name": r.name, "pred_pitch": e_pred[k, 0], "pred_yaw": e_pred[k, 1],
                         "pred_roll": e_pred[k, 2], "true_yaw": true_yaw[k],
                         "err_yaw": err[k], "confidence": conf[k]})
        peer = peer_figures(sel, e_pred, true_yaw)
        if peer is not None:
            result["peer"] = peer
    else:
        R_true = np.stack([r.R for r in sel]) if sel else np.zeros((0, 3, 3))
        e_true = geometry.matrix_to_euler_deg(R_true)
        if len(idx):
            result.update(geometry.pose_metrics(R_pred, R_true))
        else:
            result.update({k: None for k in ("n", "mae", "pitch", "yaw", "roll", "maev")})
            result["n"] = 0
        err = geometry.euler_errors_deg(e_pred, e_true)
        col = geometry.column_angles_deg(R_pred, R_true)
        result["yaw_median"] = float(np.median(err[:, 1])) if len(idx) else None
        bins = {}
        for name, m in _bins(np.abs(e_true[:, 1])):
            if m.any():
                b = {k: float(err[m, j].mean()) for j, k in enumerate(("pitch", "yaw", "roll"))}
                bins[name] = {"n": int(m.sum()), "mae": float(err[m].mean()), **b,
                              "maev": float(col[m].mean())}
            else:
                bins[name] = {"n": 0, "mae": None, "pitch": None, "yaw": None, "roll": None,
                              "maev": None}
        result["bins"] = bins
        for k, r in enumerate(sel):
            rows.append({"name": r.name,
                         **{f"pred_{a}": e_pred[k, j] for j, a in enumerate(("pitch", "yaw",
                                                                               "roll"))},
                         **{f"true_{a}": e_true[k, j] for j, a in enumerate(("pitch", "yaw",
                                                                               "roll"))},
                         **{f"err_{a}": err[k, j] for j, a in enumerate(("pitch", "yaw", "roll"))},
                         "maev": float(col[k].mean()), "confidence": conf[k]})
    missed = [records[i].name for i in np.flatnonzero(~found)]
    for name in missed:
        rows.append({"name": name, "missed": 1})
    return result, rows


def evaluate_records(predictor, records: Sequence, size: int | None = None,
                     crop: str = "landmarks", batch_size: int = 32, progress: bool = True,
                     ) -> dict[str, Any]:
    """Predict and summarise; the figures only (see :func:`summarize`)."""
    return evaluate_with_rows(predictor, records, size, crop, batch_size, progress)[0]


def evaluate_with_rows(predictor, records: Sequence, size: int | None = None,
                       crop: str = "landmarks", batch_size: int = 32, progress: bool = True,
                       ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    size = int(size or predictor.input_size or 0)
    if size <= 0:
        raise EvalError("the model does not say its input size; pass --size")
    model = predictor.inner if isinstance(predictor, FlipAveraged) else predictor
    if isinstance(model, OnnxPredictor) and model.input_size != size:
        raise EvalError(f"--size {size}: this ONNX model was exported for "
                        f"{model.input_size} px")
    M, found = predict_records(predictor, records, size, crop, batch_size, progress)
    result, rows = summarize(records, M, found, crop)
    result["input_size"] = size
    result["model"] = predictor.description
    return result, rows


# ----------------------------------------------------------------------------- outputs


def write_json(path: str | Path, result: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(result, indent=2) + "\n")


def write_rows_csv(path: str | Path, rows: list[dict[str, Any]]) -> None:
    """Per-image CSV; floats with 4 decimals, columns in first-seen order."""
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    text = csv_text(({k: (f"{v:.4f}" if isinstance(v, float | np.floating) else v)
                      for k, v in r.items()} for r in rows), cols)
    write_text_atomic(path, text)


def run_eval(data: str | Path, fmt: str, model: str | Path | None, crop: str = "landmarks",
             json_out: str | Path | None = None, per_image: str | Path | None = None,
             size: int | None = None, batch_size: int = 32, progress: bool = True,
             threads: int = 0, flip_average: bool | None = None) -> dict[str, Any]:
    """What ``asgpose eval`` does. ``flip_average`` None: the model's own default (an ONNX
    file's ``asgpose.flip_average``, off for a checkpoint), as ``asgapp`` uses it."""
    if crop not in CROPS:
        raise EvalError(f"unknown crop {crop!r}; expected one of {', '.join(CROPS)}")
    records = read_dataset(fmt, data)
    predictor = as_run(load_predictor(model, threads), flip_average)
    result, rows = evaluate_with_rows(predictor, records, size, crop, batch_size, progress)
    result["flip_average"] = isinstance(predictor, FlipAveraged)
    result["format"] = fmt
    result["data"] = str(data)
    if json_out is not None:
        write_json(json_out, result)
    if per_image is not None:
        write_rows_csv(per_image, rows)
    return result
