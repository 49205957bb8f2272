"""YuNet (2023mar) face detector through onnxruntime, with the decode of ``docs/PIPELINE.md``.

The vendored model (``asgapp/models/face_detection_yunet_2023mar.onnx``, MIT, Shiqi Yu) takes
BGR 0..255 floats, NCHW, with H and W multiples of 32. The frame is resized keeping its aspect
ratio so that its long side is at most ``det_size`` (never enlarged), then padded with zeros
on the right and bottom to a multiple of 32. The C++ client runs the same decode on
``cv::dnn`` outputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from asgpose import crop as crop_mod

from .errors import AppError, ExitCode
from .onnxproto import free_io_shapes
from .ortsession import check_providers, resolve_providers, session_options

YUNET_FILE = "face_detection_yunet_2023mar.onnx"
YUNET_SHA256 = "8f2383e4dd3cfbb4553ea8718107fc0423210dc964f9f4280604804ed2552fa4"
#: Score = sqrt(cls * obj) kept at or above this (OpenCV's 0.9 misses tilted faces).
SCORE_THRESHOLD = 0.6
#: Greedy NMS: a box is dropped when its IoU with a kept, higher-scored box is above this.
NMS_IOU = 0.3
#: Boxes whose shorter side is below this many pixels of the original frame are dropped.
MIN_FACE = 16.0
#: Default long side of the detector input, in pixels.
DET_SIZE = 640
STRIDES = (8, 16, 32)


def default_yunet_path() -> Path:
    return Path(str(resources.files("asgapp") / "models" / YUNET_FILE))


@dataclass
class Detections:
    """Faces of one frame, best score first.

    ``boxes`` ``(K, 4)`` float64 x0, y0, x1, y1 in frame pixels; ``scores`` ``(K,)``;
    ``landmarks`` ``(K, 5, 2)`` (image-left eye, image-right eye, nose, mouth left, mouth right).
    """

    boxes: np.ndarray
    scores: np.ndarray
    landmarks: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, idx: np.ndarray | slice) -> Detections:
        return Detections(self.boxes[idx], self.scores[idx], self.landmarks[idx])

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 5, 2)))


def letterbox_size(w: int, h: int, det_size: int) -> tuple[float, int, int]:
    """Resize factor and padded network size ``(scale, W32, H32)`` for a ``w`` x ``h`` frame.

    ``scale = min(1, det_size / max(w, h))``; resized size ``floor(w * scale + 0.5)``,
    ``floor(h * scale + 0.5)`` (at least 1), padded up to multiples of 32.
    """
    scale = min(1.0, det_size / float(max(w, h)))
    rw, rh = resized_size(w, h, scale)
    return scale, (rw + 31) // 32 * 32, (rh + 31) // 32 * 32


def resized_size(w: int, h: int, scale: float) -> tuple[int, int]:
    # floor(x + 0.5), not Python's round-half-even: the C++ client must get the same size.
    return max(1, math.floor(w * scale + 0.5)), max(1, math.floor(h * scale + 0.5))


def to_blob(image_bgr: np.ndarray, det_size: int) -> tuple[np.ndarray, float]:
    """``(H, W, 3)`` uint8 BGR frame -> ``(1, 3, H32, W32)`` float32 blob and the resize factor."""
    h, w = image_bgr.shape[:2]
    scale, pw, ph = letterbox_size(w, h, det_size)
    rw, rh = resized_size(w, h, scale)
    img = image_bgr if (rw, rh) == (w, h) else cv2.resize(image_bgr, (rw, rh),
                                                          interpolation=cv2.INTER_LINEAR)
    blob = np.zeros((1, 3, ph, pw), np.float32)
    blob[0, :, :rh, :rw] = img.transpose(2, 0, 1)
    return blob, scale


def region_blob(image_bgr: np.ndarray, region: np.ndarray, size: int
                ) -> tuple[np.ndarray, float, tuple[float, float]]:
    """A square region -> ``(1, 3, size, size)`` float32 blob, the factor frame -> network
    pixels and the region's corner: network pixel ``u`` is frame pixel ``u / scale + x0``.

    The same resampling as the pose crop (``asgpose.crop.crop``; the C++ client has a copy
    that gives the same pixels), not ``cv2.resize`` of a slice: a region may extend past
    the frame's edges, and the C++ client's OpenCV 4.6 would resample a slice differently.
    """
    x0, y0, x1, _ = (float(v) for v in np.asarray(region, np.float64).reshape(4))
    img = crop_mod.crop(image_bgr, np.asarray(region, np.float64), size)
    blob = np.ascontiguousarray(img.transpose(2, 0, 1)[None], np.float32)
    # crop_affine's x factor, size / (x1 - x0): the inverse of the warp's own mapping.
    return blob, size / max(x1 - x0, 1e-6), (x0, y0)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every pair: ``(N, 4)`` x ``(M, 4)`` xyxy -> ``(N, M)``; 0 for empty unions."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float = NMS_IOU) -> np.ndarray:
    """Greedy NMS. Indices kept, best score first (ties: lower index first)."""
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    iou = iou_matrix(boxes, boxes)
    suppressed = np.zeros(len(order), bool)
    for i in order:
        if suppressed[i]:
            continue
        keep.append(int(i))
        suppressed |= iou[i] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


def decode(outputs: dict[str, np.ndarray], net_w: int, net_h: int, scale: float,
           score_threshold: float = SCORE_THRESHOLD, iou_threshold: float = NMS_IOU,
           min_face: float = MIN_FACE, offset: tuple[float, float] = (0.0, 0.0)
           ) -> Detections:
    """Raw YuNet outputs (names ``cls_8`` ... ``kps_32``) -> detections in frame pixels:
    network pixels ``/ scale + offset`` (``offset``: a region's top-left corner, see
    :meth:`YuNet.detect_region`; the full frame has none)."""
    boxes, scores, kps = [], [], []
    for s in STRIDES:
        cols = net_w // s
        cls = outputs[f"cls_{s}"].reshape(-1)
        obj = outputs[f"obj_{s}"].reshape(-1)
        score = np.sqrt(np.clip(cls, 0, 1) * np.clip(obj, 0, 1))
        idx = np.nonzero(score >= score_threshold)[0]
        if len(idx) == 0:
            continue
        bb = outputs[f"bbox_{s}"].reshape(-1, 4)[idx].astype(np.float64)
        kp = outputs[f"kps_{s}"].reshape(-1, 10)[idx].astype(np.float64).reshape(-1, 5, 2)
        col = (idx % cols).astype(np.float64)
        row = (idx // cols).astype(np.float64)
        cx, cy = (col + bb[:, 0]) * s, (row + bb[:, 1]) * s
        w, h = np.exp(bb[:, 2]) * s, np.exp(bb[:, 3]) * s
        boxes.append(np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1))
        scores.append(score[idx].astype(np.float64))
        kps.append(np.stack([(col[:, None] + kp[..., 0]) * s,
                             (row[:, None] + kp[..., 1]) * s], axis=-1))
    if not boxes:
        return Detections.empty()
    det = Detections(np.concatenate(boxes) / scale, np.concatenate(scores),
                     np.concatenate(kps) / scale)
    if offset != (0.0, 0.0):
        ox, oy = float(offset[0]), float(offset[1])
        det.boxes += np.array([ox, oy, ox, oy])
        det.landmarks += np.array([ox, oy])
    side = np.minimum(det.boxes[:, 2] - det.boxes[:, 0], det.boxes[:, 3] - det.boxes[:, 1])
    det = det.take(np.nonzero(side >= min_face)[0])
    return det.take(nms(det.boxes, det.scores, iou_threshold))


class YuNet:
    """Face detector. ``detect(frame_bgr)`` -> :class:`Detections`.

    ``det_size``: long side of the detector input (smaller is faster and misses small faces).
    ``providers``: onnxruntime execution providers (``asgapp.ortsession.resolve_providers``;
    None: the CPU).
    """

    def __init__(self, model_path: str | Path | None = None, det_size: int = DET_SIZE,
                 score_threshold: float = SCORE_THRESHOLD, iou_threshold: float = NMS_IOU,
                 min_face: float = MIN_FACE, threads: int = 0,
                 spinning: bool | None = None,
                 providers: str | Sequence[str] | None = None,
                 optimization: str | None = None) -> None:
        import onnxruntime as ort

        path = Path(model_path) if model_path else default_yunet_path()
        provider_list = resolve_providers(providers)
        # Outside the try below: a bad option is a usage error, not a broken model file.
        opts = session_options(threads, spinning, optimization)
        try:
            data = path.read_bytes()
            self.session = ort.InferenceSession(free_io_shapes(data), opts,
                                                providers=provider_list)
        except Exception as e:  # onnxruntime raises several unrelated types
            raise AppError(ExitCode.MODEL_INVALID, f"cannot load face detector {path}: {e}") from e
        check_providers(self.session, provider_list, "face detector")
        self.output_names = [o.name for o in self.session.get_outputs()]
        need = {f"{k}_{s}" for k in ("cls", "obj", "bbox", "kps") for s in STRIDES}
        if not need <= set(self.output_names):
            raise AppError(ExitCode.MODEL_INVALID, f"{path} is not a YuNet 2023mar model")
        self.det_size = int(det_size)
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.min_face = min_face

    def detect(self, frame_bgr: np.ndarray) -> Detections:
        blob, scale = to_blob(frame_bgr, self.det_size)
        return self._decoded(blob, scale)

    def detect_region(self, frame_bgr: np.ndarray, region: np.ndarray, size: int
                      ) -> Detections:
        """Faces inside ``region`` (x0, y0, x1, y1, square, frame pixels; may reach outside
        the frame, which reads as black): the region resampled onto ``size`` x ``size``
        (a multiple of 32) by :func:`asgpose.crop.crop`, the crop the pose model gets too,
        and the detections mapped back to frame pixels. ``docs/PIPELINE.md`` §2, "Detection
        on a budget"."""
        blob, scale, offset = region_blob(frame_bgr, region, size)
        return self._decoded(blob, scale, offset)

    def _decoded(self, blob: np.ndarray, scale: float,
                 offset: tuple[float, float] = (0.0, 0.0)) -> Detections:
        outs = self.session.run(self.output_names, {"input": blob})
        return decode(dict(zip(self.output_names, outs, strict=True)), blob.shape[3],
                      blob.shape[2], scale, self.score_threshold, self.iou_threshold,
                      self.min_face, offset)

    __call__ = detect
