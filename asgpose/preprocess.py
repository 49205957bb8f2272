"""Crop -> network input. Plain numpy: training, export metadata and the runtime share it.

The C++ client reads the same constants from the ONNX metadata (``asgpose.*`` keys).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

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


@dataclass(frozen=True)
class InputSpec:
    """How a model wants its crops: colour order and per-channel statistics (in that order),
    and whether its runs should average each crop with its mirror (``asgpose.flip_average``:
    the file's default for test-time flip averaging, which a runtime flag overrides)."""

    color_order: str = COLOR_ORDER
    mean: tuple[float, float, float] = MEAN
    std: tuple[float, float, float] = STD
    flip_average: bool = False


def _floats(text: str | None, default: tuple[float, float, float]) -> tuple[float, float, float]:
    if not text:
        return default
    vals = tuple(float(v) for v in text.split(","))
    if len(vals) != 3:
        raise ValueError(f"expected 3 comma-separated numbers, got {text!r}")
    return vals  # type: ignore[return-value]


def spec_from_metadata(meta: Mapping[str, str]) -> InputSpec:
    """ONNX ``metadata_props`` -> :class:`InputSpec` (absent keys: this project's defaults).
    Raises ``ValueError`` on malformed values."""
    color = meta.get("asgpose.color_order", COLOR_ORDER).lower()
    if color not in ("rgb", "bgr"):
        raise ValueError(f"unknown color order {color!r}")
    flip = meta.get("asgpose.flip_average", "0")
    if flip not in ("0", "1"):
        raise ValueError(f"asgpose.flip_average must be 0 or 1, got {flip!r}")
    return InputSpec(color, _floats(meta.get("asgpose.mean"), MEAN),
                     _floats(meta.get("asgpose.std"), STD), flip == "1")


def to_network_input(crops_bgr: np.ndarray, spec: InputSpec = InputSpec()) -> np.ndarray:
    """:func:`to_input` in the colour order and statistics of ``spec``."""
    c = np.asarray(crops_bgr)
    # to_input always swaps BGR -> RGB; for a BGR model, pre-swap (a view) to undo it.
    if spec.color_order == "bgr":
        c = c[..., ::-1]
    return to_input(c, spec.mean, spec.std)


def metadata(input_size: int) -> dict[str, str]:
    """The preprocessing as ONNX ``metadata_props`` (string -> string)."""
    return {
        "asgpose.input_size": str(int(input_size)),
        "asgpose.color_order": COLOR_ORDER,
        "asgpose.mean": ",".join(f"{v:.6f}" for v in MEAN),
        "asgpose.std": ",".join(f"{v:.6f}" for v in STD),
        "asgpose.scale": f"{1.0 / 255.0:.10f}",
    }
