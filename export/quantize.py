"""Optional int8 static quantisation (onnxruntime.quantization, QDQ) for CPU inference.

The int8 file is for onnxruntime (VNNI / AMX CPUs); Debian OpenCV 4.6 does not run QDQ graphs,
so the C++ client keeps the float model. Calibration images go through the same crop and
preprocessing as evaluation: a folder with ``labels.csv`` (``--format csv``, its crop boxes) or
a plain folder of face crops (each whole image is the crop).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from asgpose.atomic import atomic_path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def calibration_inputs(folder: str | Path, size: int, limit: int = 128) -> np.ndarray:
    """``(N, 3, S, S)`` float32 network inputs from ``folder`` (at most ``limit``)."""
    import cv2

    from asgpose import crop as crop_mod
    from asgpose import preprocess

    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"calibration folder not found: {folder}")
    crops = []
    if (folder / "labels.csv").is_file():
        from asgpose.datasets.csvfolder import read_csv_dataset
        from asgpose.datasets.records import load_image

        for rec in read_csv_dataset(folder)[:limit]:
            img = load_image(rec)
            crops.append(crop_mod.crop(img, crop_mod.box_or_image(rec.box, img), size))
    else:
        files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        for p in files[:limit]:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                continue
            crops.append(crop_mod.crop(img, crop_mod.box_or_image(None, img), size))
    if not crops:
        raise ValueError(f"no calibration image in {folder}")
    return preprocess.to_input(np.stack(crops))


def quantize_int8(float_path: str | Path, out_path: str | Path, calib: np.ndarray,
                  batch: int = 8) -> Path:
    """Static int8 (QDQ, per-channel weights) copy of ``float_path``, metadata kept."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.chunks = iter([calib[i:i + batch] for i in range(0, len(calib), batch)])

        def get_next(self):
            x = next(self.chunks, None)
            return None if x is None else {"input": np.ascontiguousarray(x, np.float32)}

    out = Path(out_path)
    with atomic_path(out) as tmp:
        quantize_static(str(float_path), str(tmp), _Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, weight_type=QuantType.QInt8,
                        activation_type=QuantType.QUInt8)
        src = onnx.load(str(float_path))
        q = onnx.load(str(tmp))
        have = {p.key for p in q.metadata_props}
        for p in src.metadata_props:
            if p.key not in have:
                q.metadata_props.add(key=p.key, value=p.value)
        q.metadata_props.add(key="asgpose.quantization", value="int8 QDQ (onnxruntime)")
        onnx.save(q, str(tmp))
    return out
