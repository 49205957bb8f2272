"""Crop -> network input. Plain numpy: training, export metadata and the runtime share it.

The C++ client reads the same constants from the ONNX metadata (``asgpose.*`` keys).
"""

from __future__ import annotations

import numpy as np

#: Network colour order. Crops are BGR (OpenCV) everywhere else.
COLOR_ORDER = "rgb"
#: ImageNet statistics in RGB order, applied to pixel / 255.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def to_input(crops_bgr: np.ndarray, mean: tuple[float, float, float] = MEAN,
             std: tuple[float, float, float] = STD) -> np.ndarray:
    """``(B, S, S, 3)`` or ``(S, S, 3)`` uint8 BGR crops -> ``(B, 3, S, S)`` float32 input."""
    x = np.asarray(crops_bgr)
    if x.ndim == 3:
        x = x[None]
    x = x[..., ::-1].astype(np.float32) * (1.0 / 255.0)
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def metadata(input_size: int) -> dict[str, str]:
    """The preprocessing as ONNX ``metadata_props`` (string -> string)."""
    return {
        "asgpose.input_size": str(int(input_size)),
        "asgpose.color_order": COLOR_ORDER,
        "asgpose.mean": ",".join(f"{v:.6f}" for v in MEAN),
        "asgpose.std": ",".join(f"{v:.6f}" for v in STD),
        "asgpose.scale": f"{1.0 / 255.0:.10f}",
    }
