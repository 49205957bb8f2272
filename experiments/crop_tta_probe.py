"""Whether averaging a model over several framings of each crop helps it on real faces.

    python experiments/crop_tta_probe.py [--model app/models/asgpose_default.onnx]
                                         [--data ../shared/data/aflw-yaw-val] [--n N]

Runs the model as the runtime does (``asgapp.estimator.PoseEstimator``, with the file's own
flip averaging) on each aflw-yaw-val crop as given and on six variants: zoomed out and in by
7 % about the centre, and shifted by 3 % of the side up, down, left and right (the border
replicated). Prints the yaw MAE of each variant alone, then of the rotations averaged over
the zooms, the shifts and all seven (mean of the matrices, nearest rotation). Test-time
augmentation multiplies the pose cost by the number of crops. Validation only: nothing is fitted.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np

from asgpose import geometry

REPO = Path(__file__).resolve().parents[1]
#: variant -> (zoom, x shift, y shift); zoom > 1 shows more around the face.
VARIANTS = {"as given": (1.0, 0.0, 0.0), "zoom 0.93": (0.93, 0.0, 0.0),
            "zoom 1.07": (1.07, 0.0, 0.0), "up": (1.0, 0.0, -0.03), "down": (1.0, 0.0, 0.03),
            "left": (1.0, -0.03, 0.0), "right": (1.0, 0.03, 0.0)}
GROUPS = {"3 zooms": ("as given", "zoom 0.93", "zoom 1.07"),
          "5 shifts": ("as given", "up", "down", "left", "right"),
          "all 7": tuple(VARIANTS)}


def variant(img: np.ndarray, zoom: float, dx: float, dy: float, size: int) -> np.ndarray:
    """``img`` ``(H, W, 3)`` reframed about its centre, resized to ``(size, size, 3)``."""
    h, w = img.shape[:2]
    if (zoom, dx, dy) != (1.0, 0.0, 0.0):
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 0.0, 1.0 / zoom)
        m[0, 2] += dx * w
        m[1, 2] += dy * h
        img = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_LINEAR)


def main() -> int:
    from asgapp.estimator import PoseEstimator

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=REPO / "app" / "models" /
                    "asgpose_default.onnx")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" /
                    "aflw-yaw-val")
    ap.add_argument("--n", type=int, default=None, help="first N crops (default all)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    if not (a.data / "labels.csv").is_file() or not a.model.is_file():
        print(f"error: needs {a.data}/labels.csv and {a.model}")
        return 2
    with open(a.data / "labels.csv", newline="") as f:
        rows = list(csv.DictReader(f))[: a.n]
    yaw = np.array([float(r["yaw_deg"]) for r in rows])
    images = [cv2.imread(str(a.data / "AFLW_GT_crop" / r["name"])) for r in rows]
    est = PoseEstimator(a.model, threads=a.threads)
    size = int(est.input_size)

    def yaw_mae(m: np.ndarray) -> float:
        return float(np.abs(geometry.matrix_to_euler_deg(m)[:, 1] - yaw).mean())

    out: dict[str, np.ndarray] = {}
    for name, (zoom, dx, dy) in VARIANTS.items():
        mats = []
        for i in range(0, len(images), 64):
            crops = np.stack([variant(im, zoom, dx, dy, size) for im in images[i:i + 64]])
            mats.append(est.forward(est.to_input(crops)))
        out[name] = np.concatenate(mats)
        print(f"{name}: yaw MAE {yaw_mae(out[name]):.3f}", flush=True)
    for name, keys in GROUPS.items():
        mean = geometry.nearest_rotation(np.mean([out[k] for k in keys], axis=0))
        print(f"mean of {name}: yaw MAE {yaw_mae(mean):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
